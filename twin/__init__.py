"""The RAVEN II gold-arm digital twin: MuJoCo model, control path, replay, telemetry."""

import os as _os
import sys as _sys


def _headless_gl_default() -> None:
    """Set ``MUJOCO_GL=disable`` when the user chose no GL backend and there is no display.

    ``import mujoco`` loads its rendering context at import (mujoco.rendering.classic.gl_context):
    with ``MUJOCO_GL`` unset that is GLFW, which without an X11 or Wayland display prints
    "GLFWError: X11: The DISPLAY environment variable is missing". The twin never renders through
    MuJoCo, so on a headless Linux machine the backend is disabled before mujoco is first imported.
    A ``MUJOCO_GL`` the user set, or a display, leaves the choice to MuJoCo.
    """
    if "MUJOCO_GL" in _os.environ or "mujoco" in _sys.modules or not _sys.platform.startswith("linux"):
        return
    if _os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY"):
        return
    _os.environ["MUJOCO_GL"] = "disable"


_headless_gl_default()
