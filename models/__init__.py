"""Resource package (no code): the MJCF, the URDF, the shipped parameters and detectors (twin.resources)."""
