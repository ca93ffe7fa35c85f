"""What runs the three programs: the ``sitl`` command, the in-process runner, the demo, the
supervisor, campaigns and comparisons. It imports autopilot, sitl_plant and gcs_tools; none of
them imports it."""
