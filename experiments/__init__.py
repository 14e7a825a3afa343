"""experiments package of the RAVEN II twin testbed."""

import twin  # noqa: F401  (before mujoco loads: twin sets a headless MUJOCO_GL default)
