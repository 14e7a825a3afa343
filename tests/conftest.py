"""Shared test set-up: headless MuJoCo, and log caches in a temporary folder (never the user's)."""

import os
import tempfile

os.environ.setdefault("MUJOCO_GL", "disable")
# twin.dataset's cache folder: tests must not write into ~/.cache (RAVEN2_TWIN_CACHE_DIR wins)
os.environ["RAVEN2_TWIN_CACHE_DIR"] = tempfile.mkdtemp(prefix="raven2-twin-test-cache-")
