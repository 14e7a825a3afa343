"""Resource package (no code): the vendored real RAVEN II recordings (twin.resources; provenance in README.md)."""
