"""The Python API's conventions (issue 25 item 5): the 0-based joint index of ``Injection``,
stated and checked, and a quiet import without ``MUJOCO_GL``."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twin.injection import Injection

ROOT = Path(__file__).resolve().parents[1]


def test_the_injection_docstring_states_the_joint_convention() -> None:
    doc = Injection.__doc__ or ""
    assert "0-based" in doc and "joint=0" in doc and "--joint 1" in doc


@pytest.mark.parametrize("joint", [7, -1, 1.5, 0.0, True, "1"])
def test_a_joint_that_is_not_a_0_based_index_is_refused_with_the_convention(joint: object) -> None:
    with pytest.raises(ValueError, match=r"0-based integer index 0-6 .*--joint 1 is joint=0"):
        Injection("A", "step", joint, 0.01, 0.5)  # type: ignore[arg-type]


def test_numpy_integers_are_joints() -> None:
    assert Injection("A", "step", np.int64(2), 0.001, 0.5).joint == 2


def _import(module: str, **env: str) -> subprocess.CompletedProcess:
    clean = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    code = f"import os, {module}; print('MUJOCO_GL=' + os.environ.get('MUJOCO_GL', '<unset>'))"
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=clean | env, capture_output=True, text=True,
                          timeout=120, check=True)


@pytest.mark.parametrize("module", ["twin.trial", "experiments.recording", "detectors.registry"])
def test_importing_the_api_without_mujoco_gl_or_a_display_prints_nothing(module: str) -> None:
    out = _import(module)
    assert "GLFW" not in out.stderr and "X11" not in out.stderr, out.stderr
    assert out.stdout.strip() == "MUJOCO_GL=disable"


def test_a_users_mujoco_gl_is_kept() -> None:
    assert _import("twin.trial", MUJOCO_GL="off").stdout.strip() == "MUJOCO_GL=off"


def test_with_a_display_the_backend_is_left_to_mujoco() -> None:
    assert _import("twin", DISPLAY=":99").stdout.strip() == "MUJOCO_GL=<unset>"
