"""The RAVEN PD with quantised encoders inside MuJoCo: a small C control callback.

The batched engine (twin.replay.run_batched) runs many trials in C through mujoco.rollout, so
the controller cannot be Python. Its servo actuators on motors without an integral term are
torque actuators whose control input is the precomputed part of the law (capstan Nm):
``base = KP (mpos_d - dm) + gravity + feed-forward``. Before each actuation this callback
replaces it by what the rig's RAVEN software writes (twin.control, twin.rig):

    Q(x)  = round(x / step) step           (4000-cpr encoder, step = 2 pi / 4000 rad)
    m     = Q(q), or its low-pass y = B . (Q(q), x1, x2, x3) + A . (y1, y2, y3) on a filtered rig
    tau   = base - KP m - KD (m - m_before) / h
    count = clip(trunc(tau / Nm_per_count), +-soft clip)   (round on the legacy rig)
    force = count Nm_per_count, now or one tick later (the rig's latency)

Without the filter ``m_before = Q(q - h qdot)``, the rotor angle one step earlier (MuJoCo
integrates positions as q += h qdot with the new velocity). The state the law needs beyond the
physics lives in activations, so the callback stays a pure function of the rollout's state:
with latency the servo is an integrator actuator whose activation is the force it applies (the
callback sets its ctrl so that the step integrates the activation to the new command); the
filter's six values per motor live in six force-free integrator actuators the same way. The
e-stop cannot stop a rollout, so twin.replay tests the float law after each chunk. It acts only
on actuators tagged by ``Twin`` (``actuator_user[0] == TAG``; fields in ``USER_FIELDS``).
Valid for one physics step per 1 ms tick (the controller's period).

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
import threading
from collections.abc import Iterator
from pathlib import Path

import mujoco

from twin.dataset import default_cache_dir
from twin.rig import LPF_A, LPF_B

TAG = 4000.5  #: actuator_user[0] of an actuator this callback drives (no MJCF default is 4000.5)
#: actuator_user layout: tag, rotor qpos address, KP (Nm/rad), KD (Nm s/rad), encoder step (rad),
#: Nm per DAC count, soft clip (counts), physics step h (s), latency (0 or 1 tick: the actuator's
#: own activation holds the written torque), truncate (1: toward zero, 0: round), the act address
#: of the state filter's six values (-1: no filter), the ctrl address of their six actuators, KI
#: (Nm/(rad s)) and the act and ctrl address of the integral's actuator (-1: no integral term; with
#: one, the servo's control input is the set point in motor rad instead of the law's Nm part, and
#: the rest of the law, capstan Nm, comes in on the ctrl of a force-free actuator at extra_ctrl)
USER_FIELDS = ("tag", "qpos_adr", "kp", "kd", "step", "nm_per_count", "clip_counts", "h", "latency", "truncate",
               "filter_act", "filter_ctrl", "ki", "integral_act", "integral_ctrl", "extra_ctrl")
#: The state filter's history in its six activations: the last three raw angles, then the last
#: three filtered ones, newest first (twin.rig.StateFilter)
FILTER_STATE = 6

SOURCE = r"""
#include <math.h>
#include <mujoco/mujoco.h>

#define NFIELD 16

/* activation `act` of an integrator actuator with control address `ctrl` becomes `value` after
   this step (MuJoCo integrates act += h * ctrl) */
static void hold(mjData* d, int act, int ctrl, mjtNum value, mjtNum h) {
  d->ctrl[ctrl] = (value - d->act[act]) / h;
}

void raven_servo_control(const mjModel* m, mjData* d) {
  if (m->nuser_actuator < NFIELD) return;
  for (int i = 0; i < m->nu; i++) {
    const mjtNum* u = m->actuator_user + (size_t)i * m->nuser_actuator;
    if (u[0] != RAVEN_TAG) continue;
    int adr = (int)u[1];
    mjtNum kp = u[2], kd = u[3], step = u[4], npc = u[5], clip = u[6], h = u[7];
    int latency = (int)u[8], truncate = (int)u[9], fact = (int)u[10], fctrl = (int)u[11];
    mjtNum ki = u[12];
    int iact = (int)u[13], ictrl = (int)u[14], xctrl = (int)u[15];
    mjtNum q = d->qpos[adr];
    mjtNum now = rint(q / step) * step;
    mjtNum diff;  /* the estimate's change over the tick (rad) */
    if (fact >= 0) {
      const mjtNum* s = d->act + fact;  /* x1 x2 x3 y1 y2 y3 */
      mjtNum y = FILTER_B0 * now + FILTER_B1 * s[0] + FILTER_B2 * s[1] + FILTER_B3 * s[2]
               + FILTER_A1 * s[3] + FILTER_A2 * s[4] + FILTER_A3 * s[5];
      mjtNum next[6] = {now, s[0], s[1], y, s[3], s[4]};
      diff = y - s[3];
      now = y;
      for (int j = 0; j < 6; j++) hold(d, fact + j, fctrl + j, next[j], h);
    } else {
      mjtNum dof_vel = d->qvel[m->jnt_dofadr[m->actuator_trnid[2 * i]]];
      mjtNum before = rint((q - h * dof_vel) / step) * step;
      diff = now - before;
    }
    mjtNum tau;
    if (iact >= 0) {
      /* the set point in motor rad; the integral of its error, held in an integrator activation */
      mjtNum err = d->ctrl[i] - now;
      mjtNum integral = d->act[iact] + err * h;
      d->ctrl[ictrl] = err;
      tau = kp * err - kd * diff / h + ki * integral + d->ctrl[xctrl];
    } else {
      tau = d->ctrl[i] - kp * now - kd * diff / h;
    }
    mjtNum counts = truncate ? trunc(tau / npc) : rint(tau / npc);
    if (counts > clip) counts = clip;
    if (counts < -clip) counts = -clip;
    if (latency) hold(d, m->actuator_actadr[i], i, counts * npc, h);
    else d->ctrl[i] = counts * npc;
  }
}
"""
for _name, _value in zip(("B0", "B1", "B2", "B3"), LPF_B):
    SOURCE = SOURCE.replace(f"FILTER_{_name}", repr(_value))
for _name, _value in zip(("A1", "A2", "A3"), LPF_A):
    SOURCE = SOURCE.replace(f"FILTER_{_name}", repr(_value))
SOURCE = SOURCE.replace("RAVEN_TAG", repr(TAG))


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


_INSTALL_LOCK = threading.Lock()
_installs: list[object] = [0, None]  # [how many holders, the callback before the first]


@contextlib.contextmanager
def installed() -> Iterator[None]:
    """Install the callback as MuJoCo's control callback for the duration, then restore the
    previous one (the callback leaves untagged models alone). MuJoCo's callback is one per
    process: holders on several threads (run_batched called from several threads at once; its own
    groups share their call's one holder) share one installation, made by the first and undone by
    the last, so none is uninstalled under another's running rollout."""
    fn = library().raven_servo_control
    with _INSTALL_LOCK:
        if _installs[0] == 0:
            _installs[1] = mujoco.get_mjcb_control()
            mujoco.set_mjcb_control(fn)
        _installs[0] = int(_installs[0]) + 1  # type: ignore[call-overload]
    try:
        yield
    finally:
        with _INSTALL_LOCK:
            _installs[0] = int(_installs[0]) - 1  # type: ignore[call-overload]
            if _installs[0] == 0:
                mujoco.set_mjcb_control(_installs[1])
