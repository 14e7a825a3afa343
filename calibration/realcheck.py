"""The twin against the real 1 kHz RAVEN II recordings (``twin.realdata``), replayed as the
recording's rig ran (``twin.rig``; ``uiuc-2015`` by default, the build that recorded them).

Two checks, each on the earlier (fit) part and the later (held-out) part of a recording:

- **DAC to motion** (``dac_mvel_mpos.txt``): the recorded DAC counts drive the twin's three
  positioning motors as the whole motor command (the controller bypassed, gravity on), one tick
  after their row (the rig's latency), while the four tool motors run the rig's PD with set
  points following the twin's measured insertion (``DacPlant``). The twin's raw motor angles go
  through the rig's Butterworth before they are compared: mpos and mvel of this recording are
  the filtered angle and its 1 ms difference. (a) Restarted every ``HORIZON_S`` from a raw state
  estimated from the filtered recording (``raw_estimate``, a causal regularised deconvolution),
  the filter's history taken from the recording and the cables' stretch built by a warm-up on the
  recorded DAC before the restart (``DacPlant.restarts``): the velocity R^2 of the prediction up
  to 100 ms ahead, and its **skill over persistence** (1 - SSE / SSE of holding each restart's
  recorded velocity for the 100 ms). (b) Open loop over the whole file from its first row: the
  velocity correlation, beside the published Li model's output on the same DAC. Diagnostics:
  the insertion's force balance (``insertion_diagnostic``) and whether the DAC carries a
  gravity-shaped term with the pose (``dac_gravity_diagnostic``).
- **Servo** (``mpos_desired_mpos.csv``): the twin's closed loop (``twin.trial.run_trial``, the
  campaigns' engine, on the rig) follows the recorded motor-0 set point; lead of set point over
  motor (velocity cross-correlation at 1 kHz), the SD reduction aligning by it brings, the
  tracking error's SD, for the twin and the robot, the R^2 of the twin's tracking error against
  the robot's, and the twin's **skill over the best pure delay** of the set point (the delay that
  best predicts the robot's mpos from mpos_d on the fit part, applied to both parts). Diagnostic:
  the gravity term in the recorded tracking error (``servo_gravity_diagnostic``: is the rig
  gravity-compensated?).

Exclusion rules (the same rows for twin and robot, counted in the result):
- DAC: rows whose three DAC counts are all zero (no motor command: not in closed loop).
- Servo: rows whose set point lies outside the shoulder's software limits (the arm is held at
  its stop, not servoing: the recording's pedal-up excursion to -4 deg) and the
  ``SERVO_RECOVERY_S`` after each such run; and runs of ``FROZEN_ROWS`` or more identical set
  points (a frozen master).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout

from calibration.identify import r_squared
from twin.commands import Commands
from twin.control import estop_tripped, pid_torque, software_dac
from twin.kinematics import HOME, LOWER, MM_PER_M, UPPER
from twin.model import Twin
from twin.params import TICK, TwinParams
from twin.realdata import (
    DAC_TORQUE_SIGN,
    DacRecording,
    JointRecording,
    ModelOutput,
    ServoRecording,
    motors_to_positioning_joints,
)
from twin.rig import LPF_A, LPF_B, get_rig, lowpass, lowpass_step
from twin.telemetry import Telemetry
from twin.timebase import MS_PER_S
from twin.transmission import CAPSTAN_RADIUS, COUPLING, NM_PER_COUNT, POSITIONING, TOOL_ON_INSERTION, TRANSMISSION

HORIZON_S = 0.1  #: s, restart period and prediction horizon of check (a)
#: Fit / held-out split (fraction of each recording's rows): the earlier part is what
#: calibration.plantfit may use, the later part is only scored.
FIT_FRACTION_DAC = 0.6  #: dac_mvel_mpos.txt: 10 s -> rows 1-6000 fit, 6001-10000 held out
FIT_FRACTION_SERVO = 0.5  #: mpos_desired_mpos.csv: 9 s -> 4.5 s and 4.5 s
SERVO_RECOVERY_S = 0.25  #: s excluded after the set point returns inside the software limits
FROZEN_ROWS = 50  #: identical consecutive set points that count as a frozen master
MAX_LEAD_S = 0.2  #: s, the largest lead searched
_P = list(POSITIONING)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    if np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def split_row(n: int, fraction: float) -> int:
    """First row (0-based) of the held-out part of an n-row recording."""
    return int(round(n * fraction))


# --------------------------------------------------------------------------- DAC to motion

#: The rig realcheck and the plant fit replay by default: the build that recorded the UIUC files.
DEFAULT_RIG = "uiuc-2015"
#: Rows of the recording, up to and including a restart's row, that the raw-state estimate uses.
DECONV_WINDOW = 100
#: Hz at which the regularised deconvolution passes half of the raw angle (the filter's own cutoff).
DECONV_CUTOFF_HZ = 120.0
#: Ticks of recorded DAC the twin runs before each restart to build the states the recording
#: does not show (cable stretch, links against motors); see ``DacPlant.restarts``.
WARMUP_TICKS = 50
_TOOLS = [3, 4, 5, 6]


def deconvolution_weight(cutoff_hz: float = DECONV_CUTOFF_HZ) -> float:
    """lambda of ``raw_estimate``: the weight at which the data term |B|^2 and the roughness term
    lambda |1 - z^-1|^4 are equal at ``cutoff_hz`` (the estimate keeps half of the raw angle there)."""
    w = 2 * np.pi * cutoff_hz * TICK
    b = abs(np.dot(LPF_B, np.exp(-1j * w * np.arange(4))))
    d2 = abs(1 - np.exp(-1j * w)) ** 2
    return float((b / d2) ** 2)


_DECONV_CACHE: dict[tuple[int, float], np.ndarray] = {}


def _deconv_operator(length: int, lam: float) -> np.ndarray:
    """Matrix (3, length - 3) from the filter equations' right-hand sides of a window to the
    window's last three raw angles (newest first)."""
    key = (length, lam)
    if key not in _DECONV_CACHE:
        rows = length - 3
        g = np.zeros((rows + length - 2, length))
        for i in range(rows):  # B0 x[n] + B1 x[n-1] + B2 x[n-2] + B3 x[n-3], n = i + 3
            g[i, i + 3], g[i, i + 2], g[i, i + 1], g[i, i] = LPF_B
        for i in range(length - 2):  # sqrt(lambda) (x[n] - 2 x[n-1] + x[n-2])
            g[rows + i, i : i + 3] = np.sqrt(lam) * np.array([1.0, -2.0, 1.0])
        pinv = np.linalg.pinv(g)[:, :rows]
        _DECONV_CACHE[key] = pinv[[-1, -2, -3]]
    return _DECONV_CACHE[key]


def raw_estimate(y: np.ndarray, starts: np.ndarray, window: int = DECONV_WINDOW,
                 cutoff_hz: float = DECONV_CUTOFF_HZ) -> tuple[np.ndarray, np.ndarray]:
    """Raw (unfiltered) motor angles at and before each restart, and the raw velocity there,
    estimated from the filtered recording ``y`` (n, k) of the rig's Butterworth (``twin.rig``).

    The estimate is a **causal regularised deconvolution**: for a restart at row s, the raw angles
    x of rows s - window + 1 .. s minimise sum_n (A(z) y - B(z) x)_n^2 + lambda sum_n (x_n - 2 x_{n-1}
    + x_{n-2})^2, the filter's own difference equation (exact: y is the filter of the raw angle) plus
    a roughness penalty, with lambda from ``deconvolution_weight`` (half of the raw angle kept at
    the filter's 120 Hz cutoff). Why this one: B(z) = 0.02864 (1 + z^-1)^3 has a triple zero at the
    Nyquist frequency, so the exact inverse filter is unstable and the raw angle's content near
    500 Hz (the encoder's quantisation steps) is not in the recording at all; the penalty fills
    that null space with the smoothest angle, and below the cutoff the estimate is the inverse
    filter. Why causal: only rows up to the restart are used, as persistence uses only the
    restart's own recorded velocity; a deconvolution over the whole recording would hand the twin
    the next few milliseconds of the recording (y lags x by about 2.5 ms). Returns ``hist`` (ns,
    3, k), the raw angles at s, s-1, s-2, and ``vel`` (ns, k), the second-order backward
    difference of the estimate at s (rad/s). A restart with fewer than 8 rows behind it takes the
    filter at rest: raw = filtered, velocity the recorded 1 ms difference.
    """
    y = np.asarray(y, float)
    a1, a2, a3 = LPF_A
    lam = deconvolution_weight(cutoff_hz)
    hist = np.empty((len(starts), 3, y.shape[1]))
    vel = np.empty((len(starts), y.shape[1]))
    for i, s in enumerate(np.asarray(starts, int)):
        lo = max(0, s - window + 1)
        length = s + 1 - lo
        if length < 8:
            hist[i] = y[[s, max(s - 1, 0), max(s - 2, 0)]]
            vel[i] = (y[s] - y[max(s - 1, 0)]) / TICK
            continue
        w = y[lo : s + 1] - y[s]  # translation-invariant (the filter's DC gain is 1): keep the numbers small
        rhs = w[3:] - a1 * w[2:-1] - a2 * w[1:-2] - a3 * w[:-3]
        x = _deconv_operator(length, lam) @ rhs + y[s]
        hist[i] = x
        vel[i] = (3 * x[0] - 4 * x[1] + x[2]) / (2 * TICK)
    return hist, vel


@dataclass
class Restarts:
    """The replay's starting points: per segment the full state at its first row, the last three
    raw and filtered angles of all seven motors (newest first) and the positioning motors'
    capstan torque (Nm) on each of its ``h`` steps."""

    starts: np.ndarray
    h: int
    state0: np.ndarray
    xhist: np.ndarray
    yhist: np.ndarray
    dac_torque: np.ndarray
    #: warm-up: ticks, the rigid states at rows starts - warm (nseg, nstate), the DAC torque on those
    #: ticks (nseg, warm, 3), and which segments take it (those with ``warm`` rows behind them)
    warm: int = 0
    warm_state0: np.ndarray | None = None
    warm_torque: np.ndarray | None = None
    warmed: np.ndarray | None = None


class DacPlant:
    """The twin's plant driven by recorded DAC counts, as the recording's rig ran it.

    The positioning motors (shoulder, elbow, insertion) take the recorded DAC as their whole
    command (capstan Nm through the recorded robot's sign, gain and offset), one tick after it was
    written when the rig has ``latency_ticks`` 1 (``rt_process_preempt.cpp``: the DAC computed
    from row r's sample is written at the next cycle's boundary). With ``tool_pd`` the four tool
    motors run the rig's PD (+I where KI > 0; the rig's jaw gains) on the rig's state estimate,
    with set points tr x theta_home + m_insertion / 2.9087 from the twin's own measured insertion
    (``inv_cable_coupling.cpp``: the tool held at home, its motors paying out cable as the carriage
    moves), truncated to DAC counts, clipped at the rig's levels and applied with its latency;
    their cables pull on the insertion carriage (``twin.transmission.TOOL_ON_INSERTION``).
    Velocities come out in the rig's domain: filtered angles' 1 ms differences on a filtering
    rig, raw otherwise.
    """

    def __init__(self, params: TwinParams | None = None, load: str = "unloaded", rig: str | None = None,
                 tool_pd: bool = True) -> None:
        params = params or TwinParams()
        self.params = params if rig is None else replace(params, rig=rig)
        self.rig = self.params.rig_spec
        self.tool_pd = tool_pd
        self.twin = Twin(load, self.params)
        self.model, self.data = self.twin.model, self.twin.data
        self.twin.set_pose(HOME)
        self._template = self.twin.get_state()
        m = self.model
        self._qpos = 1 + np.arange(m.nq)  # FULLPHYSICS: time, qpos, qvel, ...
        self._qvel = 1 + m.nq + np.arange(m.nv)
        self._rotor_vel = self._qvel[self.twin.dof_rotor[_P]]
        self._rotor_pos = self._qpos[self.twin.qpos_rotor]
        self._datas = [mujoco.MjData(m) for _ in range(2)]
        self.estop_ticks = 0  #: tool-PD ticks whose DAC command exceeded the rig's e-stop (last replay)
        #: the tool motors' pull on the insertion carriage (N, (nbatch, h): the sum of their cable
        #: tensions from the written torques) on each step of the last replay; None without the tool PD
        self.tool_pull: np.ndarray | None = None
        #: the positioning motors' raw (unfiltered) angles after each step of the last replay, rad (nbatch, h, 3)
        self.raw: np.ndarray | None = None

    def torque(self, dac: np.ndarray) -> np.ndarray:
        """Capstan Nm (n, nu) for DAC counts (n, 3): the recorded robot's sign, gain and offset."""
        ctrl = np.zeros((len(dac), self.model.nu))
        ctrl[:, self.twin.act_motor[_P]] = self.positioning_torque(dac)
        return ctrl

    def positioning_torque(self, dac: np.ndarray) -> np.ndarray:
        """Capstan Nm (n, 3) of the positioning motors for DAC counts (n, 3)."""
        gain = DAC_TORQUE_SIGN * NM_PER_COUNT[_P] * np.asarray(self.params.dac_gain_scale)
        return np.asarray(dac, float) * gain + np.asarray(self.params.dac_offset_nm)

    def states(self, mpos: np.ndarray, mvel: np.ndarray) -> np.ndarray:
        """Full states (n, nstate) from motor angles and velocities (n, 3), rad, rad/s:
        links at their rigid coupling, tool joints at home, every cable unstretched."""
        n = len(mpos)
        q = np.tile(HOME, (n, 1))
        q[:, _P] = motors_to_positioning_joints(mpos)
        qd = np.zeros((n, len(HOME)))
        qd[:, _P] = motors_to_positioning_joints(mvel)
        out = np.tile(self._template, (n, 1))
        tw = self.twin
        out[:, self._qpos[tw.qpos_link]] = q
        out[:, self._qpos[tw.qpos_rotor]] = q @ COUPLING.T
        out[:, self._qvel[tw.dof_link]] = qd
        out[:, self._qvel[tw.dof_rotor]] = qd @ COUPLING.T
        return out

    @staticmethod
    def all_motors(m3: np.ndarray) -> np.ndarray:
        """All seven motor angles (..., 7) of positioning motor angles (..., 3) with the tool at
        home and the cables rigid (each tool motor at tr x home + m_insertion / 2.9087)."""
        m3 = np.asarray(m3, float)
        out = np.empty((*m3.shape[:-1], len(HOME)))
        out[..., _P] = m3
        out[..., _TOOLS] = TRANSMISSION[_TOOLS] * HOME[_TOOLS] + m3[..., 2:3] / TOOL_ON_INSERTION
        return out

    def restarts(self, rec: DacRecording, starts: np.ndarray, h: int, warm: int = WARMUP_TICKS) -> Restarts:
        """Starting points at rows ``starts`` of ``rec`` for segments of ``h`` steps: on a
        filtering rig the raw motor state from ``raw_estimate`` and the filter's history from the
        recording; otherwise the recorded state itself.

        The recording shows the motors only; the cables' stretch and the links' motion against the
        motors are states too, and a restart at the rigid coupling (cables unstretched under a
        loaded motor) rings through the first tens of ms (on the twin's own filtered output the
        rigid restart's squared error is more than 10x the warmed-up one's, and with the warm-up
        the twin predicts its own output with R^2 > 0.995: ``tests/test_realcheck.py``). So with
        ``warm`` > 0 each segment with ``warm`` rows behind it first runs the plant (tool motors
        unpowered) on the recorded DAC of those rows from the rigid state estimated there, and is then moved
        rigidly onto the motor state estimated at its restart row, keeping the stretch and the
        link-motor offsets the warm-up built: only rows up to the restart are used."""
        starts = np.asarray(starts, int)
        if self.rig.state_filter:
            hist, vel = raw_estimate(rec.mpos, starts)
            yh = np.stack([rec.mpos[np.maximum(starts - j, 0)] for j in range(3)], axis=1)
        else:
            hist = np.stack([rec.mpos[np.maximum(starts - j, 0)] for j in range(3)], axis=1)
            vel, yh = rec.mvel[starts], hist
        torque = self.positioning_torque(rec.dac)
        lat = self.rig.latency_ticks
        rows = starts[:, None] + np.arange(h)[None] - lat  # the DAC acting on each step
        rows = np.clip(rows, 0, len(rec.dac) - 1)
        out = Restarts(starts, h, self.states(hist[:, 0], vel), self.all_motors(hist), self.all_motors(yh), torque[rows])
        if warm > 0:
            pre = starts - warm
            out.warm, out.warmed = warm, pre >= 0
            pre = np.maximum(pre, 0)
            if self.rig.state_filter:
                hp, vp = raw_estimate(rec.mpos, pre)
                mp = hp[:, 0]
            else:
                mp, vp = rec.mpos[pre], rec.mvel[pre]
            out.warm_state0 = self.states(mp, vp)
            out.warm_torque = torque[np.clip(pre[:, None] + np.arange(warm)[None] - lat, 0, len(rec.dac) - 1)]
        return out

    def _moved_onto(self, warmed: np.ndarray, target: np.ndarray) -> np.ndarray:
        """States ``warmed`` (nb, nstate) moved rigidly (links, rotors, velocities alike) so that
        their positioning motors sit at those of ``target`` (rigid states of the same shape)."""
        tw = self.twin
        qpos_link, qvel_link = self._qpos[tw.qpos_link], self._qvel[tw.dof_link]
        rigid = self.states(warmed[:, self._rotor_pos[_P]], warmed[:, self._rotor_vel])
        out = warmed.copy()
        dq = target[:, qpos_link] - rigid[:, qpos_link]
        dv = target[:, qvel_link] - rigid[:, qvel_link]
        out[:, qpos_link] += dq
        out[:, self._qpos[tw.qpos_rotor]] += dq @ COUPLING.T
        out[:, qvel_link] += dv
        out[:, self._qvel[tw.dof_rotor]] += dv @ COUPLING.T
        return out

    def _tool_law(self, y_now: np.ndarray, y_prev: np.ndarray, integral: np.ndarray) -> np.ndarray:
        """The tool motors' written torque (Nm, (nb, 4)) of the rig's law (twin.control's PID and
        DAC) on filtered angles of all motors this tick and last; ``integral`` (motor rad s, (nb, 4))
        is updated in place; ticks whose command trips the rig's e-stop are counted."""
        home = TRANSMISSION[_TOOLS] * HOME[_TOOLS]
        sp = home + y_now[:, 2:3] / TOOL_ON_INSERTION
        sp_prev = home + y_prev[:, 2:3] / TOOL_ON_INSERTION
        err, mvel, mvel_d, total = (np.zeros((len(y_now), 7)) for _ in range(4))
        err[:, _TOOLS] = sp - y_now[:, _TOOLS]
        integral += err[:, _TOOLS] * TICK
        mvel[:, _TOOLS] = (y_now[:, _TOOLS] - y_prev[:, _TOOLS]) / TICK
        mvel_d[:, _TOOLS] = (sp - sp_prev) / TICK
        total[:, _TOOLS] = integral
        tau = pid_torque(self.params.servo_gains, err, mvel, mvel_d, total)  # zero on the positioning motors
        self.estop_ticks += int(np.sum(estop_tripped(self.rig, tau)))
        return software_dac(self.rig, tau)[:, _TOOLS] * NM_PER_COUNT[_TOOLS]

    def replay(self, r: Restarts, models: mujoco.MjModel | list[mujoco.MjModel] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Replay every segment of ``r`` (for each model of ``models``, segments innermost):
        the rig's measured motor angles and velocities of the positioning motors after each step,
        (nbatch, h, 3) each, rad and rad/s (filtered on a filtering rig)."""
        models = [self.model] if models is None else (list(models) if isinstance(models, list) else [models])
        nseg = len(r.starts)
        nb = len(models) * nseg
        batch = [m for m in models for _ in range(nseg)] if len(models) > 1 else models[0]
        state = np.tile(r.state0, (len(models), 1))
        xh = np.tile(r.xhist, (len(models), 1, 1))
        yh = np.tile(r.yhist, (len(models), 1, 1))
        dac = np.tile(r.dac_torque, (len(models), 1, 1))
        act = self.twin.act_motor
        self.estop_ticks = 0
        if r.warm > 0 and r.warmed.any():
            ctrl_w = np.zeros((nb, r.warm, self.model.nu))
            ctrl_w[:, :, act[_P]] = np.tile(r.warm_torque, (len(models), 1, 1))
            sw, _ = rollout.rollout(batch, self._datas, np.tile(r.warm_state0, (len(models), 1)), ctrl_w)
            moved = self._moved_onto(sw[:, -1], state)
            take = np.tile(r.warmed, len(models))
            state = np.where(take[:, None] & np.isfinite(moved).all(axis=1, keepdims=True), moved, state)
        if not self.tool_pd:
            self.tool_pull = None
            ctrl = np.zeros((nb, r.h, self.model.nu))
            ctrl[:, :, act[_P]] = dac
            out, _ = rollout.rollout(batch, self._datas, state, ctrl)
            raw = out[:, :, self._rotor_pos[_P]]
        else:
            raw = np.empty((nb, r.h, 3))
            integral = np.zeros((nb, 4))
            pending = self._tool_law(yh[:, 1], yh[:, 2], np.zeros((nb, 4)))  # the law of the row before
            ctrl = np.zeros((nb, 1, self.model.nu))
            self.tool_pull = np.empty((nb, r.h))
            x_now, y_now = xh[:, 0], yh[:, 0]
            for i in range(r.h):
                if i > 0:
                    x_prev3 = xh
                    x_now = state[:, self._rotor_pos]
                    if self.rig.state_filter:
                        y_new = lowpass_step(x_now, np.moveaxis(x_prev3, 1, 0), np.moveaxis(yh, 1, 0))
                    else:
                        y_new = x_now
                    xh = np.concatenate([x_now[:, None], xh[:, :2]], axis=1)
                    yh = np.concatenate([y_new[:, None], yh[:, :2]], axis=1)
                    y_now = y_new
                tau = self._tool_law(y_now, yh[:, 1], integral)
                applied = pending if self.rig.latency_ticks else tau
                pending = tau
                ctrl[:, 0, act[_TOOLS]] = applied
                self.tool_pull[:, i] = np.sum(applied / CAPSTAN_RADIUS[_TOOLS], axis=1)
                ctrl[:, 0, act[_P]] = dac[:, i]
                out, _ = rollout.rollout(batch, self._datas, state, ctrl)
                state = out[:, 0]
                raw[:, i] = state[:, self._rotor_pos[_P]]
        if not np.all(np.isfinite(raw)):
            raise ValueError("the DAC-driven twin diverged (non-finite state)")
        self.raw = raw
        xh0 = np.tile(r.xhist[:, :, _P], (len(models), 1, 1))
        yh0 = np.tile(r.yhist[:, :, _P], (len(models), 1, 1))
        if self.rig.state_filter:
            meas = lowpass(np.moveaxis(raw, 1, 0), (np.moveaxis(xh0, 1, 0), np.moveaxis(yh0, 1, 0)))
            meas = np.moveaxis(meas, 0, 1)
        else:
            meas = raw
        vel = np.diff(np.concatenate([yh0[:, :1], meas], axis=1), axis=1) / TICK
        return meas, vel

    def run(self, state0: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
        """Full states (nbatch, nstep, nstate) after each step of rollouts from ``state0``
        (nbatch, nstate) under ``ctrl`` (nbatch, nstep, nu): the plant alone, no rig."""
        state, _ = rollout.rollout(self.model, self._datas, state0, ctrl)
        if not np.all(np.isfinite(state)):
            raise ValueError("the DAC-driven twin diverged (non-finite state)")
        return state

    def rotor_velocity(self, state: np.ndarray) -> np.ndarray:
        """Positioning rotor velocities (..., 3), rad/s, of full states."""
        return state[..., self._rotor_vel]

    def link_position(self, state: np.ndarray) -> np.ndarray:
        """Positioning joint positions (..., 3), rad, rad, m, of full states."""
        return state[..., self._qpos[self.twin.qpos_link[_P]]]


def restart_rows(n: int, horizon: int) -> np.ndarray:
    """Rows (0-based) of the restarts of an n-row recording."""
    return np.arange(0, n - 1, horizon)


def horizon_prediction(plant: DacPlant, rec: DacRecording, horizon: int | None = None,
                       warm: int = WARMUP_TICKS) -> np.ndarray:
    """Predicted motor velocities (n, 3), rad/s, in the rig's domain: every ``horizon`` rows the
    twin restarts from the recording (``DacPlant.restarts``) and runs on the recorded DAC; row r >
    0 holds the prediction made at the last restart at or before row r - 1 (1 to ``horizon`` ms
    ahead), row 0 the recorded value."""
    horizon = horizon or int(round(HORIZON_S / TICK))
    n = len(rec.time)
    starts = restart_rows(n, horizon)
    _, vel = plant.replay(plant.restarts(rec, starts, horizon, warm=warm))
    out = np.empty((n, 3))
    out[0] = rec.mvel[0]
    for b, s in enumerate(starts):
        m = min(horizon, n - 1 - s)
        out[s + 1 : s + 1 + m] = vel[b, :m]
    return out


def persistence_prediction(rec: DacRecording, horizon: int | None = None) -> np.ndarray:
    """The baseline a twin must beat (n, 3), rad/s: each restart's recorded velocity held for the
    rows ``horizon_prediction`` predicts from it; row 0 the recorded value."""
    horizon = horizon or int(round(HORIZON_S / TICK))
    n = len(rec.time)
    idx = np.arange(n)
    held = rec.mvel[np.maximum(((idx - 1) // horizon) * horizon, 0)]
    held[0] = rec.mvel[0]
    return held


def skill(actual: np.ndarray, predicted: np.ndarray, baseline: np.ndarray) -> float:
    """1 - SSE(predicted) / SSE(baseline): 1 perfect, 0 no better than the baseline, < 0 worse."""
    sse_b = float(np.sum((actual - baseline) ** 2))
    if sse_b == 0:
        return float("nan")
    return 1.0 - float(np.sum((actual - predicted) ** 2)) / sse_b


def leave_one_out_skill(actual: np.ndarray, predicted: np.ndarray, baseline: np.ndarray, rows: np.ndarray,
                        horizon: int) -> list[float]:
    """[min, max] of the skill over the baseline on ``rows`` with any one restart segment (the
    rows predicted from one restart) left out: how much a single 100 ms segment moves the score."""
    seg = np.maximum(np.arange(len(actual)) - 1, 0) // horizon
    ids = np.unique(seg[rows])
    e_p = np.bincount(seg[rows], (actual[rows] - predicted[rows]) ** 2, minlength=ids.max() + 1)
    e_b = np.bincount(seg[rows], (actual[rows] - baseline[rows]) ** 2, minlength=ids.max() + 1)
    tp, tb = e_p.sum(), e_b.sum()
    vals = [1 - (tp - e_p[i]) / (tb - e_b[i]) for i in ids if tb - e_b[i] > 0]
    return [float(min(vals)), float(max(vals))] if vals else [float("nan"), float("nan")]


#: A joint counts as at its limit within this much of it (rad, rad, m).
LIMIT_MARGIN = np.array([np.radians(0.5), np.radians(0.5), 1e-3])


def open_loop(plant: DacPlant, rec: DacRecording) -> tuple[np.ndarray, np.ndarray]:
    """Motor velocities (n, 3), rad/s, in the rig's domain, and joint positions (n, 3) of one
    open-loop run on the whole DAC from row 0."""
    n = len(rec.time)
    meas, vel = plant.replay(plant.restarts(rec, np.array([0]), n - 1, warm=0))
    q = motors_to_positioning_joints(np.vstack([rec.mpos[:1], meas[0]]))
    return np.vstack([rec.mvel[:1], vel[0]]), q


def dac_included(rec: DacRecording) -> np.ndarray:
    """Rows in closed-loop motion: not all three DAC counts zero."""
    return ~np.all(rec.dac == 0, axis=1)


def align_model_output(li: ModelOutput, rec: DacRecording) -> tuple[np.ndarray, np.ndarray]:
    """The published model's velocities on the recording's rows, and which rows have one.

    Alignment rule: the model's row i is the recording's row i (both start at the robot's angles
    at row 1: the vendored files' first rows agree to 1.2e-4 rad). A model output with one row fewer than the
    recording has no state after the last DAC row: it covers rows 1..n-1 and the last row is left
    out of the model's correlations only. Any other length is an error naming both files."""
    n = len(rec.time)
    if len(li.mvel) == n:
        return li.mvel, np.ones(n, bool)
    if len(li.mvel) == n - 1:
        return np.vstack([li.mvel, np.zeros((1, 3))]), np.r_[np.ones(n - 1, bool), False]
    raise ValueError(f"{li.path}: {len(li.mvel)} rows, expected {n} or {n - 1} (one per row of {rec.path}, or "
                     f"one fewer: no state after the last DAC row)")


def dac_check(rec: DacRecording, params: TwinParams | None = None, li: ModelOutput | None = None,
              rig: str = DEFAULT_RIG, tool_pd: bool = True, warm: int = WARMUP_TICKS) -> tuple[dict, dict]:
    """Scores of checks (a) and (b) per motor and part, with skill over persistence, and the
    traces (motor deg/s). Also the insertion's scores with the tool motors unpowered (what the
    tool PD changes) and the gravity diagnostic of the recorded DAC."""
    plant = DacPlant(params, rig=rig, tool_pd=tool_pd)
    h100 = horizon_prediction(plant, rec, warm=warm)
    insertion = insertion_diagnostic(rec, plant)
    opened, q_open = open_loop(plant, rec)
    held = persistence_prediction(rec)
    other = horizon_prediction(DacPlant(params, rig=rig, tool_pd=not tool_pd), rec, warm=warm)
    at_limit = (q_open < LOWER[_P] + LIMIT_MARGIN) | (q_open > UPPER[_P] - LIMIT_MARGIN)
    n = len(rec.time)
    split = split_row(n, FIT_FRACTION_DAC)
    keep = dac_included(rec)
    keep[0] = False  # the first row is the initial state, not a prediction
    parts = {"fit": np.arange(n) < split, "held_out": np.arange(n) >= split}
    horizon = int(round(HORIZON_S / TICK))
    out: dict = {"rows": n, "rig": plant.rig.name, "tool_pd": tool_pd,
                 "excluded_rows_dac_all_zero": int(np.sum(np.all(rec.dac == 0, axis=1))),
                 "parts": {"fit": [1, split], "held_out": [split + 1, n]},
                 "restart_state": ("causal regularised deconvolution of the rig's filter (raw_estimate: window "
                                   f"{DECONV_WINDOW} rows, half-power at {DECONV_CUTOFF_HZ:g} Hz), filter history "
                                   "from the recording" if plant.rig.state_filter else "the recorded state"),
                 "warmup_ticks": warm, "dac_latency_ticks": plant.rig.latency_ticks, "motors": {}}
    li_vel, li_rows = align_model_output(li, rec) if li is not None else (None, None)
    for k in range(3):
        entry: dict = {}
        for part, rows in parts.items():
            sel = rows & keep
            e = {"velocity_r2_h100": r_squared(rec.mvel[sel, k], h100[sel, k]),
                 "persistence_r2_h100": r_squared(rec.mvel[sel, k], held[sel, k]),
                 "skill_h100": skill(rec.mvel[sel, k], h100[sel, k], held[sel, k]),
                 "skill_h100_leave_one_segment_out": leave_one_out_skill(rec.mvel[:, k], h100[:, k], held[:, k], sel,
                                                                         horizon),
                 "velocity_corr_open": _corr(rec.mvel[sel, k], opened[sel, k]),
                 ("velocity_r2_h100_without_tool_pd" if tool_pd else "velocity_r2_h100_with_tool_pd"):
                     r_squared(rec.mvel[sel, k], other[sel, k]),
                 ("skill_h100_without_tool_pd" if tool_pd else "skill_h100_with_tool_pd"):
                     skill(rec.mvel[sel, k], other[sel, k], held[sel, k])}
            if li is not None:
                s_li = sel & li_rows
                e["li_velocity_corr"] = _corr(rec.mvel[s_li, k], li_vel[s_li, k])
            entry[part] = e
        # diagnostic: an open-loop twin that reaches a joint limit stops following the robot there
        first = int(np.argmax(at_limit[:, k])) if at_limit[:, k].any() else n
        before = keep & (np.arange(n) < first)
        entry["open_loop_rows_at_joint_limit"] = int(at_limit[:, k].sum())
        entry["open_loop_first_row_at_joint_limit"] = first + 1 if first < n else None
        entry["velocity_corr_open_before_limit"] = _corr(rec.mvel[before, k], opened[before, k])
        if li is not None:
            s_li = before & li_rows
            entry["li_velocity_corr_before_limit"] = _corr(rec.mvel[s_li, k], li_vel[s_li, k])
        out["motors"][str(k)] = entry
    out["gravity_in_dac"] = dac_gravity_diagnostic(rec)
    out["insertion"] = insertion_diagnostic_scores(out, insertion)
    traces = {"t_s": rec.time, **{f"mvel{k}_h100": np.degrees(h100[:, k]) for k in range(3)},
              **{f"mvel{k}_open": np.degrees(opened[:, k]) for k in range(3)}}
    return out, traces


def insertion_diagnostic(rec: DacRecording, plant: DacPlant, cutoff_hz: float = 20.0) -> dict:
    """Why the insertion's motion does not follow its DAC: the force the recorded DAC puts on the
    carriage against the force the twin's model needs for the recorded motion, and what the tool
    motors can pull (at their clips; jaw 2, never clipped, at the e-stop).

    Along the carriage (N): the DAC force is the capstan torque over the capstan radius; the
    model's need is M_eff a + c_eff v + F_c sign(v) + gravity (M_eff the link's mass plus the
    insertion rotor's and the four tool rotors' inertia reflected through the coupling, c_eff and
    F_c the link's and rotors' viscous and Coulomb friction likewise, at the model's values, a and
    v from the recorded insertion motion low-passed at ``cutoff_hz``). Also the share of the DAC
    force's variance the need explains (R^2 of a least-squares fit), the tool motors' pull at
    their rig clips, and the tool pull the twin's tool PD produced in its last replay."""
    from scipy.signal import butter, filtfilt

    m, tw = plant.model, plant.twin
    ins = 2
    c_ins = COUPLING[ins, ins]  # insertion motor rad per m
    c_tool = COUPLING[_TOOLS, ins]
    data = mujoco.MjData(m)
    q = np.tile(HOME, 1)
    q[_P] = rec.jpos.mean(axis=0)
    data.qpos[tw.qpos_link] = q
    data.qpos[tw.qpos_rotor] = q @ COUPLING.T
    mujoco.mj_forward(m, data)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, data, full)
    d_link, d_rot = tw.dof_link[ins], tw.dof_rotor
    link_mass = float(full[d_link, d_link])
    m_eff = link_mass + m.dof_armature[d_rot[ins]] * c_ins**2 + float(np.sum(m.dof_armature[d_rot[_TOOLS]] * c_tool**2))
    c_eff = m.dof_damping[d_link] + m.dof_damping[d_rot[ins]] * c_ins**2 + float(np.sum(m.dof_damping[d_rot[_TOOLS]] * c_tool**2))
    f_c = m.dof_frictionloss[d_link] + m.dof_frictionloss[d_rot[ins]] * c_ins
    gravity = float(-data.qfrc_bias[d_link])  # N the carriage needs against gravity at the mean pose (rest)
    b, a = butter(2, cutoff_hz, fs=1.0 / TICK)
    x = filtfilt(b, a, rec.jpos[:, ins])
    v = np.gradient(x, TICK)
    acc = np.gradient(v, TICK)
    need = m_eff * acc + c_eff * v + f_c * np.tanh(v / 1e-4) - gravity
    f_dac = filtfilt(b, a, DAC_TORQUE_SIGN * rec.dac[:, ins] * NM_PER_COUNT[ins] * plant.params.dac_gain_scale[ins]
                     / CAPSTAN_RADIUS[ins])
    slope = float(np.polyfit(need, f_dac, 1)[0])
    r2 = r_squared(f_dac, np.polyval(np.polyfit(need, f_dac, 1), need))
    # jaw 2 is never clipped (the clip loop stops one motor short): it is bounded by the e-stop
    clip_n = np.minimum(plant.rig.clip[_TOOLS], plant.rig.estop_counts) * NM_PER_COUNT[_TOOLS] / CAPSTAN_RADIUS[_TOOLS]
    pull = plant.tool_pull
    return {"lowpass_hz": cutoff_hz, "carriage_range_mm": float(MM_PER_M * np.ptp(rec.jpos[:, ins])),
            "carriage_velocity_sd_mm_s": float(MM_PER_M * np.std(v)),
            "dac_force_mean_n": float(f_dac.mean()), "dac_force_sd_n": float(f_dac.std()),
            "model": {"effective_mass_kg": m_eff, "link_mass_kg": link_mass, "viscous_n_s_per_m": float(c_eff),
                      "coulomb_n": float(f_c), "gravity_n": gravity},
            "model_force_needed_sd_n": float(need.std()), "model_force_needed_mean_n": float(need.mean()),
            "dac_force_on_needed_slope": slope, "dac_force_explained_r2": r2,
            "tool_pull_capacity_at_clips_or_estop_n": clip_n.tolist(), "tool_pull_capacity_sum_n": float(np.sum(clip_n)),
            "twin_tool_pull_sd_n": None if pull is None else float(np.std(pull)),
            "twin_tool_pull_max_abs_n": None if pull is None else float(np.max(np.abs(pull)))}


def insertion_diagnostic_scores(out: dict, diag: dict) -> dict:
    """The insertion's diagnostic with its replay scores beside it."""
    m = out["motors"]["2"]
    return {**diag, "skill_h100": {p: m[p]["skill_h100"] for p in ("fit", "held_out")}}


def dac_gravity_diagnostic(rec: DacRecording, cutoff_hz: float = 1.0) -> dict:
    """Does the recorded DAC carry a gravity-shaped term with the pose? The twin's gravity torque
    at the recorded joints (full coupling, capstan Nm) beside the recorded DAC torque, both
    low-passed at ``cutoff_hz``: means, SDs, the regression slope of the DAC torque on gravity
    and their correlation, per motor."""
    from scipy.signal import butter, filtfilt

    from twin.kinematics import gravity_torque
    from twin.transmission import joint_forces_to_capstan

    q = np.tile(HOME, (len(rec.time), 1))
    q[:, _P] = rec.jpos
    grav = joint_forces_to_capstan(gravity_torque(q))[:, _P]
    tau = DAC_TORQUE_SIGN * rec.dac * NM_PER_COUNT[_P]
    b, a = butter(2, cutoff_hz, fs=1.0 / TICK)
    out: dict = {"lowpass_hz": cutoff_hz, "joint_range_deg_or_mm": {
        "J1": np.degrees([rec.jpos[:, 0].min(), rec.jpos[:, 0].max()]).tolist(),
        "J2": np.degrees([rec.jpos[:, 1].min(), rec.jpos[:, 1].max()]).tolist(),
        "J3": (MM_PER_M * np.array([rec.jpos[:, 2].min(), rec.jpos[:, 2].max()])).tolist()}, "motors": {}}
    for k in range(3):
        t = filtfilt(b, a, tau[:, k])
        g = grav[:, k]
        slope = float(np.polyfit(g, t, 1)[0]) if np.std(g) > 0 else float("nan")
        out["motors"][str(k)] = {"dac_torque_mean_nm": float(tau[:, k].mean()), "dac_torque_lowpass_sd_nm": float(t.std()),
                                 "gravity_mean_nm": float(g.mean()), "gravity_sd_nm": float(g.std()),
                                 "slope_dac_on_gravity": slope, "corr": _corr(t, g)}
    return out


# --------------------------------------------------------------------------- servo


def _runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """(start, end exclusive) of each run of True."""
    d = np.diff(np.r_[0, flag.astype(int), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


@dataclass(frozen=True)
class ServoExclusion:
    """Which rows of a servo recording are scored, and why the others are not."""

    keep: np.ndarray
    outside_limits: int
    recovery: int
    frozen: int


def servo_exclusion(rec: ServoRecording) -> ServoExclusion:
    """Rows not in closed-loop motion by the module's rule (the same for twin and robot)."""
    n = len(rec.mpos_d)
    j1 = rec.mpos_d / TRANSMISSION[0]
    outside = (j1 < LOWER[0]) | (j1 > UPPER[0])
    recovery = np.zeros(n, bool)
    rec_rows = int(round(SERVO_RECOVERY_S / TICK))
    for _, end in _runs(outside):
        recovery[end : end + rec_rows] = True
    recovery &= ~outside
    same = np.r_[False, np.diff(rec.mpos_d) == 0]
    frozen = np.zeros(n, bool)
    for start, end in _runs(same):
        if end - start + 1 >= FROZEN_ROWS:
            frozen[max(start - 1, 0) : end] = True
    frozen &= ~(outside | recovery)
    keep = ~(outside | recovery | frozen)
    return ServoExclusion(keep, int(outside.sum()), int(recovery.sum()), int(frozen.sum()))


def masked_lead(u: np.ndarray, y: np.ndarray, keep: np.ndarray, max_lag: int) -> tuple[int, float]:
    """Lead (rows) of u over y at the peak of their velocities' cross-correlation, and the SD
    reduction of u - y that aligning by it brings; only pairs of kept rows count (velocities are
    first differences inside runs of kept rows). ``calibration.identify.lead_frames`` is the
    same definition on a log without exclusions."""
    du, dy = np.diff(u), np.diff(y)
    ok = keep[1:] & keep[:-1]
    du = np.where(ok, du - du[ok].mean(), 0.0)
    dy = np.where(ok, dy - dy[ok].mean(), 0.0)
    n = len(du)
    cc = []
    for lag in range(max_lag + 1):
        both = ok[: n - lag] & ok[lag:]
        cc.append(np.dot(du[: n - lag], dy[lag:]) / max(both.sum(), 1))
    lag = int(np.argmax(cc))
    before = np.std((u - y)[keep])
    pair = keep[: len(u) - lag] & keep[lag:]
    after = np.std((u[: len(u) - lag] - y[lag:])[pair])
    return lag, float(1 - after / before) if before > 0 else float("nan")


def servo_commands(rec: ServoRecording) -> Commands:
    """Joint set points (1 kHz) from the recorded motor-0 set point: J1 = mpos_d0 / the shoulder
    ratio (motor 0 takes up only J1), clipped to the software limits (excluded rows only),
    every other joint held at home."""
    q = np.tile(HOME, (len(rec.mpos_d), 1))
    q[:, 0] = np.clip(rec.mpos_d / COUPLING[0, 0], LOWER[0], UPPER[0])  # COUPLING row 0 is J1 alone
    return Commands(q, f"{rec.path} (motor-0 set point)")


def servo_scores(rec: ServoRecording, twin_mpos: np.ndarray, excl: ServoExclusion) -> dict:
    """Lead, SD reduction, tracking SD (motor deg) of robot and twin; R^2 of the twin's tracking
    error against the robot's; per part."""
    n = len(rec.mpos_d)
    split = split_row(n, FIT_FRACTION_SERVO)
    max_lag = int(round(MAX_LEAD_S / TICK))
    out: dict = {"rows": n, "parts": {"fit": [1, split], "held_out": [split + 1, n]},
                 "excluded": {"outside_software_limits": excl.outside_limits, "recovery": excl.recovery,
                              "frozen_setpoint": excl.frozen}}
    for part, rows in (("fit", np.arange(n) < split), ("held_out", np.arange(n) >= split)):
        keep = excl.keep & rows
        entry: dict = {"rows_scored": int(keep.sum())}
        for who, y in (("robot", rec.mpos), ("twin", twin_mpos)):
            lag, red = masked_lead(rec.mpos_d, y, keep, max_lag)
            entry[who] = {"lead_ms": lag * TICK * MS_PER_S, "alignment_sd_reduction": red,
                          "tracking_sd_motor_deg": float(np.degrees(np.std((rec.mpos_d - y)[keep])))}
        e_robot = (rec.mpos_d - rec.mpos)[keep]
        e_twin = (rec.mpos_d - twin_mpos)[keep]
        entry["tracking_error_r2"] = r_squared(e_robot, e_twin)
        entry["lead_difference_ms"] = entry["twin"]["lead_ms"] - entry["robot"]["lead_ms"]
        out[part] = entry
    delay = best_delay(rec.mpos_d, rec.mpos, excl.keep & (np.arange(n) < split), max_lag)
    out["pure_delay_ms"] = delay * TICK * MS_PER_S
    out["pure_delay_rule"] = ("the whole-tick delay d of the set point that best predicts the robot's mpos (least "
                              "squares, mpos[r] ~ mpos_d[r - d]) on the fit part's scored rows, applied to both parts")
    for part, rows in (("fit", np.arange(n) < split), ("held_out", np.arange(n) >= split)):
        keep = excl.keep & rows & (np.arange(n) >= delay)
        delayed = rec.mpos_d[np.maximum(np.arange(n) - delay, 0)]
        out[part]["pure_delay_r2"] = r_squared(rec.mpos[keep], delayed[keep])
        out[part]["twin_r2"] = r_squared(rec.mpos[keep], twin_mpos[keep])
        out[part]["skill_over_pure_delay"] = skill(rec.mpos[keep], twin_mpos[keep], delayed[keep])
    return out


def best_delay(u: np.ndarray, y: np.ndarray, keep: np.ndarray, max_lag: int) -> int:
    """The whole-row delay d in 0..max_lag minimising the mean of (y[r] - u[r - d])^2 over kept
    rows r >= d: the best pure-delay predictor of y from u."""
    n = len(u)
    best, best_cost = 0, np.inf
    for d in range(max_lag + 1):
        sel = keep.copy()
        sel[:d] = False
        cost = np.mean((y[d:] - u[: n - d])[sel[d:]] ** 2) if sel.any() else np.inf
        if cost < best_cost:
            best, best_cost = d, cost
    return best


def servo_telemetry(rec: ServoRecording, params: TwinParams, engine: str = "batched") -> Telemetry:
    """The twin's clean 1 kHz telemetry (``twin.trial``'s path, unloaded) following the recorded
    set point (``servo_commands``) on ``params``' rig: one row per recorded row."""
    from twin.trial import run_trial

    tel = run_trial(servo_commands(rec), None, load="unloaded", params=params, engine=engine).clean
    if len(tel) != len(rec.mpos_d):
        raise ValueError(f"twin returned {len(tel)} rows for {len(rec.mpos_d)} set points")
    return tel


def servo_check(rec: ServoRecording, params: TwinParams | None = None, engine: str = "batched",
                rig: str = DEFAULT_RIG) -> tuple[dict, dict]:
    """The twin's closed loop on the recorded set point, run by the engine on ``rig`` (the
    parameters' ``rig`` set to it): scores and the trace (motor deg)."""
    params = replace(params or TwinParams(), rig=rig)
    twin_mpos = servo_telemetry(rec, params, engine).mpos[:, 0]
    excl = servo_exclusion(rec)
    out = servo_scores(rec, twin_mpos, excl)
    out["engine"] = engine
    out["rig"] = params.rig
    out["gravity_in_tracking_error"] = servo_gravity_diagnostic(rec, excl)
    return out, {"t_s": rec.time, "mpos0": np.degrees(twin_mpos)}


def servo_gravity_diagnostic(rec: ServoRecording, excl: ServoExclusion, kp: float = 0.30) -> dict:
    """Is the recorded servo gravity-compensated? Without compensation the shoulder's PD carries
    gravity itself, so its tracking error mpos_d - mpos holds a term G(J1) / KP (capstan gravity
    torque over the shoulder's KP, the other joints taken at home: this file records motor 0
    only); with compensation that term is absent. Least squares of the tracking error on G / KP,
    the set point's velocity and acceleration (the lag), sign(mvel) (Coulomb) and a constant,
    on the scored rows of each part: the coefficient of G / KP is about 1 without compensation,
    0 with it."""
    from scipy.signal import butter, filtfilt

    from twin.kinematics import gravity_torque
    from twin.transmission import joint_forces_to_capstan

    n = len(rec.mpos)
    q = np.tile(HOME, (n, 1))
    q[:, 0] = rec.mpos / COUPLING[0, 0]
    g = joint_forces_to_capstan(gravity_torque(q))[:, 0] / kp
    b, a = butter(2, 5.0, fs=1.0 / TICK)
    v = np.gradient(filtfilt(b, a, rec.mpos_d), TICK)
    x = np.c_[g, v, np.gradient(v, TICK), np.sign(np.gradient(filtfilt(b, a, rec.mpos), TICK)), np.ones(n)]
    err = rec.mpos_d - rec.mpos
    split = split_row(n, FIT_FRACTION_SERVO)
    out: dict = {"kp": kp, "regressors": ["gravity / KP (motor rad)", "set-point velocity", "set-point acceleration",
                                          "sign(mvel)", "1"]}
    for part, rows in (("fit", np.arange(n) < split), ("held_out", np.arange(n) >= split)):
        sel = excl.keep & rows
        coef, *_ = np.linalg.lstsq(x[sel], err[sel], rcond=None)
        rest, *_ = np.linalg.lstsq(x[sel][:, 1:], err[sel], rcond=None)
        e = err[sel]
        total = float(np.sum((e - e.mean()) ** 2))
        sse_with, sse_without = float(np.sum((e - x[sel] @ coef) ** 2)), float(np.sum((e - x[sel][:, 1:] @ rest) ** 2))
        out[part] = {"gravity_coefficient": float(coef[0]), "lag_s": float(coef[1]),
                     "r2_with_gravity": 1 - sse_with / total, "r2_without_gravity": 1 - sse_without / total,
                     "gravity_over_kp_sd_motor_deg": float(np.degrees(np.std(g[sel])))}
    return out


def write_trace(path: Path, columns: dict) -> None:
    """CSV with a header, one row per input row (%.9g)."""
    names = list(columns)
    table = np.column_stack([np.asarray(columns[c], float) for c in names])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt="%.9g")


def realcheck(directory: str | Path, params: TwinParams | None = None, trace_dir: str | Path | None = None,
              params_label: str = "facts", rig: str = DEFAULT_RIG, tool_pd: bool = True,
              warm: int = WARMUP_TICKS) -> dict:
    """Both checks on the recordings in ``directory`` (any subset; a missing file skips its part),
    replayed and run on ``rig`` (default the UIUC recordings' own, whatever rig ``params``
    names); ``tool_pd``: the tool motors under their PD during the DAC replay."""
    from twin import realdata

    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: not a directory of RAVEN II recordings")
    params = params or TwinParams()
    files = {name: (directory / name).is_file() for name in
             (realdata.DAC_FILE, realdata.LI_FILE, realdata.SERVO_FILE, realdata.JOINT_FILE)}
    get_rig(rig)  # a clear error for an unknown build
    out: dict = {"directory": str(directory), "params": params_label, "rig": rig, "params_rig": params.rig,
                 "files_present": files, "skipped": {},
                 "rules": {"dac": "rows with all three DAC counts zero are excluded",
                           "servo": f"rows with the set point outside the shoulder's software limits, the "
                                    f"{SERVO_RECOVERY_S} s after each such run, and runs of >= {FROZEN_ROWS} "
                                    f"identical set points are excluded",
                           "dac_fit_fraction": FIT_FRACTION_DAC, "servo_fit_fraction": FIT_FRACTION_SERVO,
                           "horizon_s": HORIZON_S}}
    trace_dir = Path(trace_dir) if trace_dir is not None else None
    if files[realdata.DAC_FILE]:
        rec = realdata.read_dac(directory / realdata.DAC_FILE)
        li = realdata.read_li(directory / realdata.LI_FILE) if files[realdata.LI_FILE] else None
        if li is None:
            out["skipped"]["li"] = f"{realdata.LI_FILE} not in {directory}: no published-model baseline"
        out["dac"], traces = dac_check(rec, params, li, rig=rig, tool_pd=tool_pd, warm=warm)
        if trace_dir is not None:
            write_trace(trace_dir / "realcheck_dac.csv", traces)
    else:
        out["skipped"]["dac"] = f"{realdata.DAC_FILE} not in {directory}: DAC-to-motion check skipped"
    if files[realdata.SERVO_FILE]:
        rec_s = realdata.read_servo(directory / realdata.SERVO_FILE)
        out["servo"], traces = servo_check(rec_s, params, rig=rig)
        if trace_dir is not None:
            write_trace(trace_dir / "realcheck_servo.csv", traces)
    else:
        out["skipped"]["servo"] = f"{realdata.SERVO_FILE} not in {directory}: servo check skipped"
    if files[realdata.JOINT_FILE]:
        out["transmission"] = transmission_check(realdata.read_joint123(directory / realdata.JOINT_FILE))
    return out


def transmission_check(rec: JointRecording) -> dict:
    """Largest gap between the recorded joints and the facts' coupling of the recorded motors."""
    q = motors_to_positioning_joints(rec.mpos)
    gap = np.abs(q - rec.jpos).max(axis=0)
    ratio = float(np.polyfit(rec.jpos[:, 0], rec.mpos[:, 0], 1)[0])
    return {"max_gap_deg_j1_j2": [float(np.degrees(gap[0])), float(np.degrees(gap[1]))],
            "max_gap_mm_j3": float(gap[2] * MM_PER_M), "shoulder_ratio_fitted": ratio,
            "shoulder_ratio_facts": float(TRANSMISSION[0])}
