"""The RAVEN II gold-arm digital twin: MuJoCo model, control path, replay, telemetry."""
