"""The RAVEN PD with quantised encoders inside MuJoCo: a small C control callback.

The batched engine (twin.replay.run_batched) runs many trials in C through mujoco.rollout, so
the controller cannot be Python. Its servo actuators on motors without an integral term are
plain torque actuators whose control input is the precomputed part of the law (capstan Nm):
``base = KP (mpos_d - dm) + gravity + feed-forward``. Before each actuation this callback
replaces it by what the RAVEN software writes (twin.control, facts section 3):

    Q(x) = round(x / step) step                  (4000-cpr encoder, step = 2 pi / 4000 rad)
    tau  = base - KP Q(q) - KD (Q(q) - Q(q - h qdot)) / h
    ctrl = clip(round(tau / Nm_per_count), +-soft clip) Nm_per_count     (the DAC)

``q - h qdot`` is the rotor angle one step earlier (MuJoCo integrates positions as
q += h qdot with the new velocity), so the callback is a pure function of the state, as a
rollout needs. It acts only on actuators tagged by ``Twin`` (``actuator_user[0] == TAG``);
their user data hold the rotor's qpos address, KP, KD, the encoder step, Nm per count, the
soft clip and h. Valid for one physics step per 1 ms tick (the controller's period).

The source is compiled on first use with the C compiler (``cc``, or ``$CC``) against the
headers shipped in the mujoco wheel and cached in the project's cache directory
(twin.dataset.default_cache_dir), keyed by the source and the MuJoCo version.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import mujoco

from twin.dataset import default_cache_dir

TAG = 4000.5  #: actuator_user[0] of an actuator this callback drives (no MJCF default is 4000.5)
#: actuator_user layout: tag, rotor qpos address, KP (Nm/rad), KD (Nm s/rad), encoder step (rad),
#: Nm per DAC count, soft clip (counts), physics step h (s)
USER_FIELDS = ("tag", "qpos_adr", "kp", "kd", "step", "nm_per_count", "clip_counts", "h")

SOURCE = r"""
#include <math.h>
#include <mujoco/mujoco.h>

#define NFIELD 8

void raven_servo_control(const mjModel* m, mjData* d) {
  if (m->nuser_actuator < NFIELD) return;
  for (int i = 0; i < m->nu; i++) {
    const mjtNum* u = m->actuator_user + (size_t)i * m->nuser_actuator;
    if (u[0] != RAVEN_TAG) continue;
    int adr = (int)u[1];
    mjtNum kp = u[2], kd = u[3], step = u[4], npc = u[5], clip = u[6], h = u[7];
    mjtNum q = d->qpos[adr];
    mjtNum dof_vel = d->qvel[m->jnt_dofadr[m->actuator_trnid[2 * i]]];
    mjtNum now = rint(q / step) * step;
    mjtNum before = rint((q - h * dof_vel) / step) * step;
    mjtNum tau = d->ctrl[i] - kp * now - kd * (now - before) / h;
    mjtNum counts = rint(tau / npc);
    if (counts > clip) counts = clip;
    if (counts < -clip) counts = -clip;
    d->ctrl[i] = counts * npc;
  }
}
""".replace("RAVEN_TAG", repr(TAG))


class ServoBuildError(RuntimeError):
    """The quantised servo's C callback could not be compiled or loaded."""


_LIB: ctypes.CDLL | None = None


def library() -> ctypes.CDLL:
    """The compiled callback library (compiled and cached on first use)."""
    global _LIB
    if _LIB is not None:
        return _LIB
    include = Path(mujoco.__file__).resolve().parent / "include"
    key = hashlib.sha256((SOURCE + mujoco.__version__).encode()).hexdigest()[:16]
    out = default_cache_dir() / f"raven_servo_{key}.so"
    if not out.exists():
        cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
        if cc is None:
            raise ServoBuildError("the batched engine's quantised servo needs a C compiler: none found as $CC, cc or gcc")
        if not (include / "mujoco" / "mujoco.h").exists():
            raise ServoBuildError(f"the mujoco wheel has no C headers at {include}")
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp) / "raven_servo.c"
            src.write_text(SOURCE)
            lib_tmp = Path(tmp) / out.name
            cmd = [cc, "-O2", "-shared", "-fPIC", f"-I{include}", str(src), "-o", str(lib_tmp), "-lm"]
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                raise ServoBuildError(f"compiling the quantised servo failed ({' '.join(cmd)}):\n{done.stderr}")
            os.replace(lib_tmp, out)  # atomic: concurrent builders leave one complete file
    try:
        _LIB = ctypes.CDLL(str(out))
    except OSError as exc:
        raise ServoBuildError(f"loading the quantised servo {out} failed: {exc}") from exc
    return _LIB


@contextlib.contextmanager
def installed() -> Iterator[None]:
    """Install the callback as MuJoCo's control callback for the duration, then restore the
    previous one (the callback leaves untagged models alone)."""
    fn = library().raven_servo_control
    previous = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(fn)
    try:
        yield
    finally:
        mujoco.set_mjcb_control(previous)
