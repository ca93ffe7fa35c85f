"""Ground-station tools that command the autopilot over MAVLink."""
