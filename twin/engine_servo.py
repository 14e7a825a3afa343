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

/* ---- autonomous mode's loop of periods (twin.autonomous, engine "c") ----
   A registered model copy is one trial: at every tick the callback computes what twin.replay's
   _servo_controls and twin.autonomous's correction compute in Python, here from the rollout's own
   state, so one rollout spans many 50 ms correction periods. Layout: AutoTrial._fields_ in Python. */
#define AUTO_SLOTS 4096

typedef struct {
  const mjModel* model;
  int n, settle, phase, period, fresh, delay, obs_kind, gravity_mode, last_tick, nu;
  int qpos_rotor[7], act_servo[7], act_extra[7], integral[7];
  double t0, h, period_s, gain, step, g, vff;
  double kp[7], kd[7];
  double coupling[49], coupling_inv[49], gravity_out[49];
  double lower[7], upper[7], error_limit[3];
  double dh[24];            /* per DH row: alpha, a, theta offset, d offset */
  int dh_joint[6], dh_kind[6];   /* joint index or -1; 0 revolute, 1 prismatic, 2 fixed */
  double mass[3], com[9];
  double u_from[3], u_to[3];
  const double* path;       /* (n, 7) the target path's set points, the settle's held first */
  const double* a_off;      /* (n, 7) logged-command offsets (A) */
  const double* obs;        /* (n, 7) observation offsets of the reported joints */
  const double* dm;         /* (n, 7) the C-loop's motor offsets */
  const double* dm_vel;     /* (n, 7) and their rate */
  double* pre;              /* (delay + 1, 7) logged poses of the ticks before the first */
  double* out_ctrl;         /* (n, nu) the controls each tick acted on */
  double* out_logged;       /* (n, 7) the desired pose logged each tick */
  double* out_u;            /* (n, 3) the correction each tick */
} auto_trial;

static const mjModel* volatile auto_keys[AUTO_SLOTS];
static auto_trial* volatile auto_trials[AUTO_SLOTS];
static volatile int auto_high = 0;  /* slots below it may be in use (0: none registered, no search) */

/* register a trial (Python holds a lock around add and remove); its slot, or -1 when all are taken */
int raven_auto_add(auto_trial* t) {
  for (int s = 0; s < AUTO_SLOTS; s++) {
    if (auto_keys[s] == 0) {
      auto_trials[s] = t;
      __sync_synchronize();
      auto_keys[s] = t->model;
      if (s + 1 > auto_high) auto_high = s + 1;
      return s;
    }
  }
  return -1;
}

void raven_auto_remove(int s) {
  if (s < 0 || s >= AUTO_SLOTS) return;
  auto_keys[s] = 0;
  __sync_synchronize();
  auto_trials[s] = 0;
  while (auto_high > 0 && auto_keys[auto_high - 1] == 0) auto_high--;
}

static void matvec7(const double* a, const double* x, double* y) {
  for (int i = 0; i < 7; i++) { double s = 0; for (int j = 0; j < 7; j++) s += a[7 * i + j] * x[j]; y[i] = s; }
}

/* frames 1..upto of joints q in frame 0, each 4x4 row-major (twin.kinematics.frames) */
static void auto_frames(const auto_trial* t, const double* q, int upto, double f[][16]) {
  for (int i = 0; i < upto; i++) {
    double alpha = t->dh[4 * i], a = t->dh[4 * i + 1], theta = t->dh[4 * i + 2], dd = t->dh[4 * i + 3];
    int j = t->dh_joint[i];
    if (j >= 0) { if (t->dh_kind[i] == 0) theta += q[j]; else dd += q[j]; }
    double ca = cos(alpha), sa = sin(alpha), ct = cos(theta), st = sin(theta);
    double s[16] = {ct, -st, 0, a,  st * ca, ct * ca, -sa, -sa * dd,  st * sa, ct * sa, ca, ca * dd,  0, 0, 0, 1};
    if (i == 0) { for (int k = 0; k < 16; k++) f[0][k] = s[k]; continue; }
    for (int r = 0; r < 4; r++)
      for (int c = 0; c < 4; c++) {
        double v = 0;
        for (int k = 0; k < 4; k++) v += f[i - 1][4 * r + k] * s[4 * k + c];
        f[i][4 * r + c] = v;
      }
  }
}

static void cross3(const double* a, const double* b, double* c) {
  c[0] = a[1] * b[2] - a[2] * b[1]; c[1] = a[2] * b[0] - a[0] * b[2]; c[2] = a[0] * b[1] - a[1] * b[0];
}

/* capstan gravity feed-forward (7) at set point q (twin.kinematics.gravity_torque, Rig.gravity_to_capstan) */
static void auto_gravity(const auto_trial* t, const double* q, double* out) {
  double f[3][16], com[3][3], tau[7] = {0, 0, 0, 0, 0, 0, 0}, grav[3] = {-t->g, 0, 0};
  for (int i = 0; i < 7; i++) out[i] = 0;
  if (t->gravity_mode == 0) return;
  auto_frames(t, q, 3, f);
  for (int i = 0; i < 3; i++)
    for (int r = 0; r < 3; r++)
      com[i][r] = f[i][4 * r] * t->com[3 * i] + f[i][4 * r + 1] * t->com[3 * i + 1] + f[i][4 * r + 2] * t->com[3 * i + 2]
                + f[i][4 * r + 3];
  for (int k = 0; k < 3; k++) {
    double z[3] = {f[k][2], f[k][6], f[k][10]}, o[3] = {f[k][3], f[k][7], f[k][11]};
    int j = t->dh_joint[k];
    if (t->dh_kind[k] == 1) {
      double msum = 0;
      for (int i = k; i < 3; i++) msum += t->mass[i];
      tau[j] = -(z[0] * msum * grav[0] + z[1] * msum * grav[1] + z[2] * msum * grav[2]);
    } else {
      double moment[3] = {0, 0, 0}, c[3];
      for (int i = k; i < 3; i++) for (int r = 0; r < 3; r++) moment[r] += t->mass[i] * (com[i][r] - o[r]);
      cross3(moment, grav, c);
      tau[j] = -(z[0] * c[0] + z[1] * c[1] + z[2] * c[2]);
    }
  }
  matvec7(t->gravity_out, tau, out);  /* diagonal: gearbox / transmission; coupled: C^-T x gearbox */
}

/* the logged desired pose of call tick k (k < 0: the ticks before the call) */
static const double* auto_logged(const auto_trial* t, int k) {
  return k >= 0 ? t->out_logged + 7 * k : t->pre + 7 * (t->delay + 1 + k);
}

/* the integral increment of J1-J3 from the reported joints at call tick k (twin.autonomous._correction_step) */
static void auto_correct(const auto_trial* t, const mjData* d, int k, double* du) {
  double mq[7], rep[7], f[6][16], target[6][16], jac[9], err[3], x[3];
  for (int i = 0; i < 7; i++) mq[i] = rint(d->qpos[t->qpos_rotor[i]] / t->step) * t->step;
  matvec7(t->coupling_inv, mq, rep);
  const double* off = t->obs + 7 * k;
  if (t->obs_kind == 1) {
    for (int i = 0; i < 7; i++) rep[i] += off[i];
  } else if (t->obs_kind == 2) {  /* C-consistent: whole encoder counts of the offset's motor motion */
    double cm[7], dmq[7], dq[7];
    matvec7(t->coupling, off, cm);
    for (int i = 0; i < 7; i++) dmq[i] = rint((mq[i] + cm[i]) / t->step) * t->step - mq[i];
    matvec7(t->coupling_inv, dmq, dq);
    for (int i = 0; i < 7; i++) rep[i] += dq[i];
  }
  const double* p = t->path + 7 * k;
  for (int i = 3; i < 7; i++) rep[i] = p[i];
  auto_frames(t, p, 6, target);
  auto_frames(t, rep, 6, f);
  double tip[3] = {f[5][3], f[5][7], f[5][11]};
  for (int r = 0; r < 3; r++) err[r] = target[5][4 * r + 3] - tip[r];
  for (int i = 0; i < 3; i++) {  /* DH rows 0-2 move joints 0-2 */
    double z[3] = {f[i][2], f[i][6], f[i][10]}, o[3] = {f[i][3], f[i][7], f[i][11]}, po[3], c[3];
    int j = t->dh_joint[i];
    if (t->dh_kind[i] == 1) { c[0] = z[0]; c[1] = z[1]; c[2] = z[2]; }
    else { for (int r = 0; r < 3; r++) po[r] = tip[r] - o[r]; cross3(z, po, c); }
    for (int r = 0; r < 3; r++) jac[3 * r + j] = c[r];
  }
  /* solve jac x = err (Gaussian elimination, partial pivoting) */
  double a[3][4];
  for (int r = 0; r < 3; r++) { for (int c = 0; c < 3; c++) a[r][c] = jac[3 * r + c]; a[r][3] = err[r]; }
  for (int c = 0; c < 3; c++) {
    int piv = c;
    for (int r = c + 1; r < 3; r++) if (fabs(a[r][c]) > fabs(a[piv][c])) piv = r;
    if (piv != c) for (int q = 0; q < 4; q++) { double tmp = a[c][q]; a[c][q] = a[piv][q]; a[piv][q] = tmp; }
    for (int r = c + 1; r < 3; r++) {
      double fac = a[r][c] / a[c][c];
      for (int q = c; q < 4; q++) a[r][q] -= fac * a[c][q];
    }
  }
  for (int r = 2; r >= 0; r--) {
    double s = a[r][3];
    for (int c = r + 1; c < 3; c++) s -= a[r][c] * x[c];
    x[r] = s / a[r][r];
  }
  for (int i = 0; i < 3; i++) {
    double e = x[i] > t->error_limit[i] ? t->error_limit[i] : (x[i] < -t->error_limit[i] ? -t->error_limit[i] : x[i]);
    du[i] = t->gain * t->period_s * e;
  }
}

static void auto_tick(auto_trial* t, mjData* d) {
  int k = (int)llround((d->time - t->t0) / t->h);
  if (k < 0 || k >= t->n) return;
  int local = k - t->settle;  /* the trial's own tick (negative in the settle) */
  if (k != t->last_tick) {
    if (local >= 0 && (t->phase + local) % t->period == 0 && !(t->fresh && local == 0)) {
      double du[3];
      auto_correct(t, d, k, du);
      for (int i = 0; i < 3; i++) { t->u_from[i] = t->u_to[i]; t->u_to[i] += du[i]; }
    }
    double frac = local >= 0 ? (double)((t->phase + local) % t->period) / t->period : 0.0;
    double* u = t->out_u + 3 * k;
    double* logged = t->out_logged + 7 * k;
    const double* p = t->path + 7 * k;
    const double* a = t->a_off + 7 * k;
    for (int i = 0; i < 3; i++) u[i] = t->u_from[i] + (t->u_to[i] - t->u_from[i]) * frac;
    for (int i = 0; i < 7; i++) {
      double c = p[i] + (i < 3 ? u[i] : 0.0);
      c = c < t->lower[i] ? t->lower[i] : (c > t->upper[i] ? t->upper[i] : c);
      logged[i] = c + a[i];
    }
    if (k == 0 && t->fresh) for (int j = 0; j <= t->delay; j++) for (int i = 0; i < 7; i++) t->pre[7 * j + i] = logged[i];
    t->last_tick = k;
  }
  double mpos_d[7], before[7], grav[7];
  const double* sp = auto_logged(t, k - t->delay);
  matvec7(t->coupling, sp, mpos_d);
  if (k == 0 && t->fresh) for (int i = 0; i < 7; i++) before[i] = mpos_d[i];
  else matvec7(t->coupling, auto_logged(t, k - 1 - t->delay), before);
  auto_gravity(t, sp, grav);
  const double* dm = t->dm + 7 * k;
  const double* dmv = t->dm_vel + 7 * k;
  for (int i = 0; i < 7; i++) {
    double ff = grav[i] + t->kd[i] * t->vff * ((mpos_d[i] - before[i]) / t->h);
    if (t->integral[i]) {
      d->ctrl[t->act_servo[i]] = mpos_d[i] - dm[i];
      d->ctrl[t->act_extra[i]] = ff - t->kd[i] * dmv[i];
    } else {
      d->ctrl[t->act_servo[i]] = t->kp[i] * (mpos_d[i] - dm[i] + (ff - t->kd[i] * dmv[i]) / t->kp[i]);
    }
  }
  double* out = t->out_ctrl + (size_t)t->nu * k;
  for (int i = 0; i < t->nu; i++) out[i] = d->ctrl[i];
}

void raven_servo_control(const mjModel* m, mjData* d) {
  if (m->nuser_actuator < NFIELD) return;
  for (int s = 0, high = auto_high; s < high; s++) {
    if (auto_keys[s] == m) { auto_tick(auto_trials[s], d); break; }
  }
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


_I7, _D7, _D49 = ctypes.c_int * 7, ctypes.c_double * 7, ctypes.c_double * 49
_PTR = ctypes.POINTER(ctypes.c_double)


class AutoTrial(ctypes.Structure):
    """One trial of autonomous mode's loop of periods in C (the source's ``auto_trial``, field by
    field): its model copy (the registry's key), sizes, addresses, gains, the kinematic and gravity
    constants, the correction's state and the per-tick arrays it reads and writes (filled in by
    twin.autonomous; the callback reads and writes them while the rollout steps the trial)."""

    _fields_ = [
        ("model", ctypes.c_void_p),
        *((f, ctypes.c_int) for f in ("n", "settle", "phase", "period", "fresh", "delay", "obs_kind", "gravity_mode",
                                      "last_tick", "nu")),
        *((f, _I7) for f in ("qpos_rotor", "act_servo", "act_extra", "integral")),
        *((f, ctypes.c_double) for f in ("t0", "h", "period_s", "gain", "step", "g", "vff")),
        ("kp", _D7), ("kd", _D7), ("coupling", _D49), ("coupling_inv", _D49), ("gravity_out", _D49),
        ("lower", _D7), ("upper", _D7), ("error_limit", ctypes.c_double * 3), ("dh", ctypes.c_double * 24),
        ("dh_joint", ctypes.c_int * 6), ("dh_kind", ctypes.c_int * 6), ("mass", ctypes.c_double * 3),
        ("com", ctypes.c_double * 9), ("u_from", ctypes.c_double * 3), ("u_to", ctypes.c_double * 3),
        *((f, _PTR) for f in ("path", "a_off", "obs", "dm", "dm_vel", "pre", "out_ctrl", "out_logged", "out_u")),
    ]


_AUTO_LOCK = threading.Lock()


@contextlib.contextmanager
def registered(trials: list[AutoTrial]) -> Iterator[None]:
    """Register ``trials`` with the callback for the duration (their models' rollouts then run
    autonomous mode's loop in C); the arrays their pointers name must outlive it."""
    lib = library()
    slots = []
    try:
        with _AUTO_LOCK:
            for t in trials:
                s = lib.raven_auto_add(ctypes.byref(t))
                if s < 0:
                    raise RuntimeError("autonomous mode in C: more trials registered at once than the callback's "
                                       "4096 slots")
                slots.append(s)
        yield
    finally:
        with _AUTO_LOCK:
            for s in slots:
                lib.raven_auto_remove(s)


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
        lib = ctypes.CDLL(str(out))
    except OSError as exc:
        raise ServoBuildError(f"loading the quantised servo {out} failed: {exc}") from exc
    lib.raven_auto_add.argtypes = [ctypes.c_void_p]
    lib.raven_auto_add.restype = ctypes.c_int
    lib.raven_auto_remove.argtypes = [ctypes.c_int]
    lib.raven_auto_remove.restype = None
    _LIB = lib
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
