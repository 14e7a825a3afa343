"""experiments package of the RAVEN II twin testbed."""
