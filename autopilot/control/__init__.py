"""The cascade's stages, each a pure class (state and setpoint in, command out)."""
