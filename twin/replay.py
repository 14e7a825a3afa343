"""Closed-loop replay of master commands through the twin, with or without an injection.

Two engines that must agree (tests/test_replay.py, tests/test_rig.py), each running the rig's
control path (twin.rig: the RAVEN software build; public-logs by default):
- ``run_reference``: a Python loop over ``mj_step`` with the full RAVEN control path of
  twin.control (the software's motor angle estimate, first-difference velocity, gravity
  compensation at the reported joints, the float law, DAC truncation, e-stop test and soft clip,
  one tick from sample to actuation).
- ``run_batched``: many trials in C through ``mujoco.rollout``, a thread per group of trials, with
  the RAVEN law inside the engine (twin.model), run by a C control callback (twin.engine_servo)
  on every motor: 4000-cpr encoder quantisation (and the UIUC build's low-pass), raw 1 ms
  first-difference velocity, the integral on the tool motors, DAC truncation and soft clip, the
  rig's latency. Precomputed per tick: the set point, gravity compensation at the *desired*
  pose (every 5 ticks, interpolated) and velocity feed-forward folded into the servo's input
  (so the soft clip applies to their sum, as on the robot), a C-loop injection folded in as
  KP (mpos_d - dm) - KD d(dm)/dt, a torque injection on the plain motor actuators (added after
  the DAC, unrounded). The float law the software logs and its e-stop test are recomputed from
  the rotor angles after the rollout. On the legacy rig (the twin before the rigs) the motors
  with an integral term use MuJoCo's PID actuator plugin, with exact velocity and no
  quantisation; so do all motors when the physics is sub-stepped (a timestep under 1 ms), where
  the callback could not hold the law over a tick. What it leaves out against the reference:
  gravity at the reported rather than the desired pose, and the DAC rounding of a torque
  injection (experiments/benchmarks/engine_agreement.py measures each).
Both return a ``RawRun``; twin.trial turns it into telemetry.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import itertools
import os
import threading
import time
from collections.abc import Callable
from concurrent import futures
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from mujoco import rollout

from twin import engine_servo
from twin.commands import Commands
from twin.control import TICK, Controller, dac_write, estop_tripped, software_dac
from twin.engine_servo import FILTER_STATE
from twin.injection import TORQUE_POINTS, Injection
from twin.kinematics import gravity_torque
from twin.model import Twin
from twin.params import ServoGains
from twin.rig import LEGACY, NO_CLIP, Rig, StateFilter, lowpass
from twin.throughput import cores_available
from twin.transmission import GEARBOX, N_JOINTS, NM_PER_COUNT, joints_to_motors, motors_to_joints, quantise_motor

SETTLE_S = 0.5  #: s the arm holds the first command before recording starts
BATCH_CHUNK_S = 10.0  #: s of rollout per call when creep is off (bounds memory)


class SimulationError(RuntimeError):
    """The simulation diverged (NaN state, a MuJoCo warning, a reset)."""


@dataclass(frozen=True)
class RawRun:
    """Per-tick record of one run (n ticks at 1 kHz, time 0 at the first command).

    q_link, q_rotor: true positions at the start of each tick (rad, m); jpos_d: the desired
    pose as logged (with an A injection; the servo acts on it ``setpoint_delay`` later);
    tau_ctrl: the controller's capstan torque as written without a torque injection (Nm);
    tau_written: what reached the motors (Nm);
    dac: the counts written; creep: each cable's rest-length shift at the end (m);
    final_state: the full physics state at the end (to continue the run), when the engine keeps it.
    The software's own record of each tick (twin.rig; None from code before the rigs):
    tau_law: the float law (PD + gravity) computed this tick, before truncation and clip (Nm),
    what the source logs as tau; dac_cmd: the counts it commanded this tick (the twin's sign),
    written one tick later on a build with latency; mpos_sw: the motor angles the software read
    (the quantised encoder angle, or its low-pass on a filtered build), rad.
    """

    time: np.ndarray
    q_link: np.ndarray
    q_rotor: np.ndarray
    jpos_d: np.ndarray
    tau_ctrl: np.ndarray
    tau_written: np.ndarray
    dac: np.ndarray
    creep: np.ndarray
    final_state: np.ndarray | None = None
    tau_law: np.ndarray | None = None
    dac_cmd: np.ndarray | None = None
    mpos_sw: np.ndarray | None = None
    rig: str | None = None  #: the twin.rig preset the run emulated (None: before the rigs, i.e. legacy)
    #: s, the first tick whose command tripped the rig's e-stop (settle included; the twin runs on
    #: as if it were disabled, twin.control.estop_tripped), None if none
    estop_s: float | None = None
    #: the twin.sensor model its telemetry reads through (None: the rig's default)
    sensor: str | None = None
    #: ticks the engine stepped to make this run (its settle hold included): the run's physics
    #: cost, which a stage's efficiency divides by the raw mj_step rate (twin.throughput)
    ticks: int = 0
    #: the true rotor angles (7,) at the tick before the first (the settle's last tick, or a continued
    #: run's start state stepped back one tick by its velocity: the angle whose encoder reading the
    #: software differenced for its first velocity); None for a run whose first tick has no
    #: predecessor (its velocity is zero there, as after Controller.reset)
    q_rotor_before: np.ndarray | None = None

    def take(self, index: np.ndarray | slice) -> RawRun:
        """The ticks at ``index`` (creep and final state kept; ``q_rotor_before`` the tick before the first taken)."""
        per_tick = ("time", "q_link", "q_rotor", "jpos_d", "tau_ctrl", "tau_written", "dac", "tau_law", "dac_cmd", "mpos_sw")
        ticks = np.arange(len(self.time))[index]
        first = int(ticks[0]) if ticks.size else 0
        before = self.q_rotor_before if first == 0 else self.q_rotor[first - 1].copy()
        return dataclasses.replace(self, q_rotor_before=before,
                                   **{f: None if getattr(self, f) is None else getattr(self, f)[index] for f in per_tick})


@dataclass(frozen=True)
class _Plan:
    """Per-tick inputs of a run including the settle prefix."""

    time: np.ndarray  # s, negative during settling
    jpos_d: np.ndarray  # desired pose as logged, incl. A
    setpoint: np.ndarray  # what the servo acts on: jpos_d delayed by the gains' setpoint_delay
    torque: np.ndarray  # B, capstan Nm
    loop_offset: np.ndarray  # C-loop joint offsets the controller sees
    settle: int
    previous: np.ndarray | None = None  # set point of the tick before a continued run's first
    #: C-loop joint offsets the controller saw on the tick before a continued run's first (None: a run
    #: from rest, or no C-loop step or ramp: the first tick's offset rate is zero)
    loop_previous: np.ndarray | None = None

    def loop_motor_before(self) -> np.ndarray | None:
        """``loop_previous`` in motor rad (7,), from the same two-row product as the first tick's
        offset (a row's product does not depend on the rows beside it), or None."""
        if self.loop_previous is None:
            return None
        return joints_to_motors(np.stack([self.loop_previous, self.loop_offset[0]]))[0]


def first_loop_rate(dm0: np.ndarray, before: np.ndarray | None) -> np.ndarray:
    """The C-loop offset's rate over a call's first tick (motor rad/s, (7,)): from the offset of the tick
    before it (``_Plan.loop_motor_before``; a continued run), else zero (a run from rest). ``dm0``: the
    first tick's offset, motor rad. Both engines' one rule (``_servo_controls``, twin.autonomous's C engine)."""
    return np.zeros_like(dm0) if before is None else (dm0 - before) / TICK


def injected(injection: Injection | None, time: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What an injection adds on the command path at run times ``time`` (n,) s (negative: the
    settle hold, before any onset): the logged desired pose's offsets (A), the torque (B points,
    capstan Nm) and the C-loop's joint offsets the controller sees, each (n, 7), zero where the
    injection acts elsewhere."""
    zero = np.zeros((len(time), N_JOINTS))
    a = b = c = zero
    if injection is not None:
        offsets = injection.joint_offsets(np.where(time >= 0, time, -1.0))
        if injection.point == "A":
            a = offsets
        elif injection.point in TORQUE_POINTS:
            b = offsets
        elif injection.point == "C-loop":
            c = offsets
    return a, b, c


def _plan(commands: Commands, injection: Injection | None, settle_s: float, delay_ticks: int = 0,
          history: np.ndarray | None = None) -> _Plan:
    """``history``: the logged desired poses of the ticks before these commands (a continued
    run), from which the first ``delay_ticks`` set points come; else the first pose is held."""
    settle = int(round(settle_s / TICK))
    q = np.vstack([np.repeat(commands.jpos_d[:1], settle, axis=0), commands.jpos_d])
    time = (np.arange(len(q)) - settle) * TICK
    a, b, c = injected(injection, time)
    logged = q + a
    continued = history is not None and len(history) > 0
    h = np.asarray(history, float) if continued else logged[:1]
    # at least delay + 1 earlier poses (the oldest repeated): the delayed set points and the one
    # before the first tick, from which a continued run's first desired velocity comes
    ext = np.vstack([np.repeat(h[:1], max(0, delay_ticks + 1 - len(h)), axis=0), h, logged])
    first = len(ext) - len(logged) - delay_ticks
    setpoint = ext[first : first + len(logged)]
    # a continued run's C-loop offset one tick before its first, on its own clock (an injection carried on
    # from an earlier call): the offset's rate over the first tick, so the D term sees a step or ramp there
    # as one call would (noise has no value between its draws, and each call draws its own: it restarts)
    loop_previous = None
    if continued and injection is not None and injection.point == "C-loop" and injection.pattern != "noise":
        loop_previous = injection.offsets_before_start()
    return _Plan(time, logged, setpoint, b, c, settle, ext[first - 1] if continued else None, loop_previous)


def _tension(model: mujoco.MjModel, data: mujoco.MjData, tendons: np.ndarray) -> np.ndarray:
    """Spring tension per cable (N, positive when stretched past the dead band)."""
    return _spring_tension(data.ten_length[tendons], model.tendon_lengthspring[tendons], model.tendon_stiffness[tendons])


def _spring_tension(length: np.ndarray, band: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """Spring tension (N) of cables of ``length`` (..., c) m with dead band ``band`` (..., c, 2)
    m (low, high) and ``stiffness`` (c,) N/m: elementwise, so any stack of trials gives each
    trial's bits."""
    lo, hi = band[..., 0], band[..., 1]
    stretch = np.where(length > hi, length - hi, np.where(length < lo, length - lo, 0.0))
    return stiffness * stretch


def _check(twin: Twin, data: mujoco.MjData, t_expected: float, where: str) -> None:
    if not np.all(np.isfinite(data.qpos)) or not np.all(np.isfinite(data.qvel)):
        raise SimulationError(f"{where}: NaN in the state at t = {t_expected:.3f} s")
    if abs(data.time - t_expected) > 1e-6:
        raise SimulationError(f"{where}: MuJoCo reset the simulation near t = {t_expected:.3f} s (unstable)")
    for i, w in enumerate(data.warning):
        if w.number:
            raise SimulationError(
                f"{where}: MuJoCo warning {mujoco.mjtWarning(i).name} at t = {t_expected:.3f} s (unstable simulation)"
            )


def run_reference(twin: Twin, commands: Commands, injection: Injection | None = None, settle_s: float = SETTLE_S) -> RawRun:
    """Replay ``commands`` through the full RAVEN control path in a Python loop over mj_step."""
    if twin.servo_in_engine:
        raise ValueError("run_reference needs a Twin built with servo_in_engine=False")
    plan = _plan(commands, injection, settle_s, twin.params.gains.setpoint_delay_ticks)
    model, data = twin.model, twin.data
    twin.set_pose(commands.jpos_d[0])
    twin.set_creep(np.zeros(7))
    rig = twin.params.rig_spec
    ctrl = Controller(twin.params.servo_gains, rig)
    estimate = StateFilter() if rig.state_filter else None
    creep_rate = np.asarray(twin.params.creep.rate)
    creep_every = int(round(twin.params.creep.update_period / TICK))
    creep = np.zeros(7)
    n_all, sub = len(plan.time), twin.substeps
    q_link = np.empty((n_all, 7))
    q_rotor = np.empty((n_all, 7))
    tau_ctrl = np.empty((n_all, 7))
    tau_written = np.empty((n_all, 7))
    tau_law = np.empty((n_all, 7))
    mpos_sw = np.empty((n_all, 7))
    dac = np.empty((n_all, 7), np.int64)
    dac_cmd = np.empty((n_all, 7), np.int64)
    inject_b = injection is not None and injection.point in TORQUE_POINTS
    applied = np.zeros(7)  # counts the DAC holds before the first tick's command arrives (latency)
    t0 = data.time
    for k in range(n_all):
        q_link[k] = data.qpos[twin.qpos_link]
        q_rotor[k] = data.qpos[twin.qpos_rotor]
        mpos = quantise_motor(q_rotor[k])
        if estimate is not None:
            mpos = estimate.step(mpos)
        mpos_sw[k] = mpos
        jpos = motors_to_joints(mpos) + plan.loop_offset[k]
        tau_law[k] = ctrl.torque(joints_to_motors(jpos), jpos, joints_to_motors(plan.setpoint[k]))
        dac_cmd[k] = software_dac(rig, tau_law[k])
        applied = applied if rig.latency_ticks else dac_cmd[k]
        tau_ctrl[k] = applied * NM_PER_COUNT
        if inject_b:
            dac[k], tau_written[k] = dac_write(tau_ctrl[k], plan.torque[k], rig=NO_CLIP)
        else:
            dac[k], tau_written[k] = applied, tau_ctrl[k]
        if rig.latency_ticks:
            applied = dac_cmd[k]
        data.ctrl[twin.act_motor] = tau_written[k]
        for _ in range(sub):
            mujoco.mj_step(model, data)
        _check(twin, data, t0 + (k + 1) * TICK, "reference replay")
        last = k + 1 == n_all
        if creep_rate.any() and ((k + 1) % creep_every == 0 or last):
            # tension at the present pose (mj_step leaves ten_length at the step's start), and
            # the final partial period credited, as the batched engine does
            mujoco.mj_fwdPosition(model, data)
            span = ((k + 1) % creep_every or creep_every) * TICK
            creep += twin.params.creep.elongation_rate(_tension(model, data, twin.tendon)) * span
            twin.set_creep(creep)
    keep = slice(plan.settle, None)
    before = q_rotor[plan.settle - 1].copy() if plan.settle else None
    return RawRun(
        plan.time[keep], q_link[keep], q_rotor[keep], plan.jpos_d[keep], tau_ctrl[keep], tau_written[keep], dac[keep], creep,
        twin.get_state(), tau_law[keep], dac_cmd[keep], mpos_sw[keep], rig.name,
        _first_estop(plan.time, estop_tripped(rig, tau_law)), twin.params.sensor, n_all, before,
    )


GRAVITY_EVERY = 5  #: ticks between exact gravity evaluations in the batched engine
JUMP = 1e-4  #: rad (or m) per tick above which a set-point change counts as a jump (10x the recorded speeds)


def gravity_feedforward(jpos_d: np.ndarray, every: int = GRAVITY_EVERY, rig: Rig = LEGACY) -> np.ndarray:
    """Capstan gravity compensation (n, 7) at the desired poses, evaluated every ``every`` ticks,
    at the last, and on both sides of every jump (a set-point change above ``JUMP`` in one tick:
    a step or noise injection), linearly interpolated between. At the recorded speeds this is
    exact to a hundredth of a DAC count (2.7e-4 Nm); tests/test_replay.py holds it to half."""
    return gravity_feedforwards([jpos_d], every, rig)[0]


def gravity_feedforwards(setpoints: list[np.ndarray], every: int = GRAVITY_EVERY, rig: Rig = LEGACY) -> list[np.ndarray]:
    """``gravity_feedforward`` of several trials' set points, their knots' kinematics evaluated
    in one call: per row the same arithmetic, so each result equals its own call's, except that
    numpy's matrix products on a single row may differ in the last bit (1e-17 Nm) from the same
    row among many (a one-tick trial's single knot). ``rig``: the build's gravity mode and constant.
    Trials of equal length are interpolated in one pass (``_interp_knots``, np.interp's arithmetic)."""
    lengths = {len(q) for q in setpoints}
    if len(lengths) == 1:
        # trials of equal length as one run of m n ticks: knot i n + k is trial i's knot k (tick 0
        # and n - 1 are knots of every trial, so no tick interpolates across two trials), the
        # kinematics get the rows the per-trial concatenation gives, in its order
        n, m = lengths.pop(), len(setpoints)
        stacked = np.stack(setpoints)
        mask = np.zeros((m, n), bool)
        mask[:, ::every] = True
        mask[:, n - 1] = True
        if n > 1:
            jump = np.any(np.abs(np.diff(stacked, axis=1)) > JUMP, axis=2)
            mask[:, :-1] |= jump
            mask[:, 1:] |= jump
        knots = np.flatnonzero(mask)
        g = rig.gravity_to_capstan(gravity_torque(stacked.reshape(m * n, -1)[knots], g=rig.gravity_g))
        if np.all(np.isfinite(g)):
            return list(_interp_knots(m * n, knots, g).reshape(m, n, -1))
    knots = []
    for jpos_d in setpoints:
        n = len(jpos_d)
        jumps = np.flatnonzero(np.any(np.abs(np.diff(jpos_d, axis=0)) > JUMP, axis=1))
        knots.append(np.unique(np.r_[np.arange(0, n, every), n - 1, jumps, jumps + 1]))
    g_all = rig.gravity_to_capstan(gravity_torque(np.concatenate([q[k] for q, k in zip(setpoints, knots)]), g=rig.gravity_g))
    out, first = [], 0
    for jpos_d, k in zip(setpoints, knots):
        g = g_all[first : first + len(k)]
        first += len(k)
        ticks = np.arange(len(jpos_d))
        out.append(np.column_stack([np.interp(ticks, k, g[:, j]) for j in range(g.shape[1])]))
    return out


def _interp_knots(n: int, knots: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``np.interp`` of ticks 0..n-1 on integer ``knots`` (K,) (sorted, unique, the last n - 1)
    for every column of ``values`` (..., K, c) at once, (..., n, c) (``_interp_at``)."""
    return _interp_at(np.arange(n), knots, values)


def _interp_at(ticks: np.ndarray, knots: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``np.interp`` at integer ``ticks`` (t,) on integer ``knots`` (K,) (sorted, unique, the
    last at or after the last tick) for every column of ``values`` (..., K, c) at once, (..., t, c):
    the knot's value on a knot, else slope (x - x_j) + y_j with slope (y_j+1 - y_j) / (x_j+1 - x_j),
    numpy's arithmetic for finite values, so each column is the bits np.interp gives
    (tests/test_replay.py)."""
    j = np.searchsorted(knots, ticks, side="right") - 1
    nxt = np.minimum(j + 1, len(knots) - 1)
    x = knots.astype(float)
    y, y_next = values[..., j, :], values[..., nxt, :]
    with np.errstate(invalid="ignore", divide="ignore"):  # on a knot (x_j+1 = x_j at the last) the knot's value is taken
        between = (y_next - y) / (x[nxt] - x[j])[:, None] * (ticks - x[j])[:, None] + y
    return np.where((x[j] == ticks)[:, None], y, between)


class _ChunkedGravity:
    """``gravity_feedforwards`` of m trials of n ticks (set points (m, n, 7)) chunk by chunk:
    the knots of the first chunk's ticks first, every other knot in one more kinematics call
    (``rest``, which run_batched makes while the first chunk's physics runs), then any chunk's
    ticks interpolated from them: the same knots, rows and arithmetic, so the same bits as the
    whole run's feed-forward (a call of at least two rows, where a row's kinematics do not depend
    on the rows beside it; tests/test_replay.py)."""

    def __init__(self, setpoints: np.ndarray, rig: Rig, first_chunk: int, every: int = GRAVITY_EVERY) -> None:
        m, n, _ = setpoints.shape
        self.m, self.n, self.rig, self.setpoints, self.first_chunk = m, n, rig, setpoints, first_chunk
        mask = np.zeros((m, n), bool)
        mask[:, ::every] = True
        mask[:, n - 1] = True
        if n > 1:
            jump = np.any(np.abs(np.diff(setpoints, axis=1)) > JUMP, axis=2)
            mask[:, :-1] |= jump
            mask[:, 1:] |= jump
        self.knots = np.flatnonzero(mask)  # knot i n + k: trial i's knot k (the trials laid end to end)
        self.values = np.zeros((len(self.knots), setpoints.shape[2]))
        local = self.knots % n
        # every knot up to one spacing past the first chunk's last tick holds that chunk's brackets
        first = local <= min(n - 1, first_chunk - 1 + every)
        if np.count_nonzero(~first) < 2:
            first[:] = True
        self._todo = [np.flatnonzero(first), np.flatnonzero(~first)]
        self._evaluate(self._todo.pop(0))

    def _evaluate(self, rows: np.ndarray) -> None:
        if len(rows):
            q = self.setpoints.reshape(self.m * self.n, -1)[self.knots[rows]]
            self.values[rows] = self.rig.gravity_to_capstan(gravity_torque(q, g=self.rig.gravity_g))

    def rest(self) -> None:
        """Evaluate the knots after the first chunk's (once)."""
        while self._todo:
            self._evaluate(self._todo.pop(0))

    def chunk(self, lo: int, hi: int) -> np.ndarray:
        """Feed-forward (m, hi - lo, 7) of ticks lo..hi-1 of every trial."""
        if lo > 0 or hi > self.first_chunk:
            self.rest()
        ticks = (np.arange(self.m)[:, None] * self.n + np.arange(lo, hi)[None]).ravel()
        if np.all(np.isfinite(self.values)):
            return _interp_at(ticks, self.knots, self.values).reshape(self.m, hi - lo, -1)
        out = np.empty((self.m, hi - lo, self.values.shape[1]))  # np.interp's own handling of non-finite values
        for i in range(self.m):
            own = (self.knots >= i * self.n) & (self.knots < (i + 1) * self.n)
            for c in range(self.values.shape[1]):
                out[i, :, c] = np.interp(np.arange(lo, hi), self.knots[own] - i * self.n, self.values[own, c])
        return out


@dataclass(frozen=True)
class _Stacked:
    """The plans of m trials of n ticks stacked for ``_servo_controls`` (each (m, n, 7)), and
    per trial the set point before the first tick of a continued run in motor rad ((1, 7), None
    where the run starts from rest: its first set point is taken)."""

    setpoint: np.ndarray
    loop_offset: np.ndarray
    torque: np.ndarray
    before: list[np.ndarray | None]
    #: per trial the C-loop offset of the tick before a continued run's first, motor rad (7,) (None: none)
    loop_before: list[np.ndarray | None]

    @classmethod
    def of(cls, plans: list[_Plan]) -> _Stacked:
        before = [None if p.previous is None else joints_to_motors(p.previous[None]) for p in plans]
        return cls(np.stack([p.setpoint for p in plans]), np.stack([p.loop_offset for p in plans]),
                   np.stack([p.torque for p in plans]), before, [p.loop_motor_before() for p in plans])


def _servo_controls(twin: Twin, plans: _Stacked, gravity: np.ndarray, gains: ServoGains, lo: int = 0,
                    hi: int | None = None) -> np.ndarray:
    """(m, hi - lo, nu) controls of ticks lo..hi-1 of m trials for the in-engine servo and the
    plain motors; ``gravity``: the capstan gravity feed-forward (m, hi - lo, 7) of those ticks at
    the plans' set points (gravity_feedforwards, _ChunkedGravity); ``gains``: the rig's servo
    gains (``TwinParams.servo_gains``). All trials in one pass of elementwise arithmetic and one
    (k, 7) x (7, 7) product per trial (a stacked matmul; from lo > 0 it includes the tick before,
    so k >= 2, where a row's product does not depend on the rows beside it): each tick's controls
    are the bits a call of its own over the whole run gives, and the engine computes the next
    chunk's while the physics runs."""
    kp, kd = np.asarray(gains.kp), np.asarray(gains.kd)
    if np.any(kp <= 0):
        raise ValueError("the batched engine needs KP > 0 on every motor (the servo reference divides by it)")
    n = plans.setpoint.shape[1]
    hi = n if hi is None else hi
    if lo == 0:
        rows = max(hi, min(n, 2))  # a single-row product may differ in the last bit from the same row among others
        mpos_d = joints_to_motors(plans.setpoint[:, :rows])[:, :hi]
        before = np.stack([mpos_d[i, :1] if b is None else b for i, b in enumerate(plans.before)])
        mvel_d = np.diff(np.concatenate([before, mpos_d], axis=1), axis=1) / TICK
        dm = joints_to_motors(plans.loop_offset[:, :rows])[:, :hi]
        dm_vel = np.concatenate([np.zeros((len(dm), 1, 7)), np.diff(dm, axis=1) / TICK], axis=1)
        for i, b in enumerate(plans.loop_before):  # a continued run's C-loop rate over its first tick
            dm_vel[i, 0] = first_loop_rate(dm[i, 0], b)
    else:
        mpos_d = joints_to_motors(plans.setpoint[:, lo - 1 : hi])
        mvel_d = np.diff(mpos_d, axis=1) / TICK
        mpos_d = mpos_d[:, 1:]
        dm = joints_to_motors(plans.loop_offset[:, lo - 1 : hi])
        dm_vel = np.diff(dm, axis=1) / TICK
        dm = dm[:, 1:]
    feedforward = gravity + kd * gains.velocity_feedforward * mvel_d
    ctrl = np.zeros((*mpos_d.shape[:2], twin.model.nu))
    pid = twin.servo_is_pid
    integral = twin.servo_integral  # callback servos with KI: their input is the set point (motor rad)
    # Affine servos take the feed-forward and the C-loop offset's derivative (-KD d(dm)/dt)
    # inside the reference, so the soft clip bounds the sum. PID-plugin servos would integrate
    # both, so for them the reference is the offset position only and the rest goes to the
    # plain motor (their tau_ctrl adds it back, see run_batched).
    affine_ref = mpos_d - dm + (feedforward - kd * dm_vel) / kp
    # the quantised servos (twin.engine_servo) take the same law's precomputed part in capstan Nm
    servo = np.where(twin.servo_quantised, kp * affine_ref, affine_ref)
    ctrl[:, :, twin.act_servo] = np.where(pid, (mpos_d - dm) / GEARBOX, np.where(integral, mpos_d - dm, servo))
    ctrl[:, :, twin.act_motor] = plans.torque[:, lo:hi] + np.where(pid, feedforward - kd * dm_vel, 0.0)
    # the callback's integral servos take the rest of the law on a force-free input, inside the DAC
    for k in np.flatnonzero(integral):
        ctrl[:, :, twin.act_extra[k]] = feedforward[:, :, k] - kd[k] * dm_vel[:, :, k]
    return ctrl


class BatchedEngine:
    """What run_batched needs besides the trials, built once for a chain of continued calls on
    one twin with the same number of trials: per trial a copy of the model (the cables' creep is
    per trial, in each copy's spring rest lengths; copied from ``twin.model`` at the first
    creeping call), the MjData it steps, a scratch MjData and the force sensors' addresses.
    twin.autonomous continues its runs once per 50 ms correction period, and building these
    every call was most of its cost. Each call sets everything it reads: the copies' rest
    lengths from the trials' creep, and every MjData is reset before use, so a call with an
    engine returns exactly what the same call without one does (tests/test_replay.py).

    With more than one thread the trials are split into ``threads`` contiguous groups (``parts``),
    each stepped by a thread of its own that runs its group's whole chunk loop: the rollout on one
    MjData (MuJoCo steps it on that thread with the GIL released) and the Python between chunks
    (controls, gravity, creep, checks). So one group's Python runs while the other groups' physics
    does, where one rollout over all trials on a thread pool left a core idle during the Python
    between chunks (docs/benchmarks.md, issue 21)."""

    def __init__(self, twin: Twin, n_trials: int, threads: int | None = None, split: bool = True) -> None:
        if n_trials < 1:
            raise ValueError(f"BatchedEngine: need at least one trial, got {n_trials}")
        self.twin, self.n_trials = twin, n_trials
        groups = _thread_groups(n_trials, threads)
        self.threads = len(groups)
        model = twin.model
        # split: a group (and an MjData) per thread; else one group whose rollout steps its trials
        # on a pool of the threads (twin.autonomous: its Python per 50 ms call is not worth a thread)
        self.groups = groups if split else [np.arange(n_trials)]
        self.datas = [[mujoco.MjData(model) for _ in range(1 if split else self.threads)] for _ in self.groups]
        self.scratch = [mujoco.MjData(model) for _ in self.groups]
        # a rollout object per group, its own pool where it steps on several threads: MuJoCo's
        # persistent pool is one per process, which concurrent callers would resize under each other
        self.rollouts = [rollout.Rollout(nthread=0 if len(d) == 1 else len(d)) for d in self.datas]
        self.force_adr = {
            kind: np.array([model.sensor(f"{model.actuator(int(a)).name}_force").adr[0] for a in acts])
            for kind, acts in (("servo", twin.act_servo), ("motor", twin.act_motor))
        }
        self._copies: list[mujoco.MjModel] | None = None
        #: wall seconds each group's rollouts took, summed over this engine's calls (what MuJoCo
        #: stepped; the rest of a call's wall time is the Python around it: ``raven2-twin bench``)
        self.rollout_s = [0.0 for _ in self.groups]

    def copies(self) -> list[mujoco.MjModel]:
        """One model per trial (made on first use)."""
        if self._copies is None:
            self._copies = [copy.copy(self.twin.model) for _ in range(self.n_trials)]
        return self._copies

    def reset(self) -> None:
        """Clear every MjData (a fresh call's starting point: no solver warm start carried)."""
        for d in (*(d for ds in self.datas for d in ds), *self.scratch):
            mujoco.mj_resetData(self.twin.model, d)


def _thread_groups(n_trials: int, threads: int | None = None) -> list[np.ndarray]:
    """The trials' indices split into contiguous groups of near-equal size, one per thread
    (``threads``: None for one per CPU; never more groups than trials)."""
    count = max(1, min(threads or os.cpu_count() or 1, n_trials))
    return list(np.array_split(np.arange(n_trials), count))


#: held while run_batched touches the twin's own model and MjData, which calls of it made on several
#: threads at once would share (nothing in the project makes such calls today; run_batched's own
#: groups never touch them)
_TWIN_LOCK = threading.Lock()
_POOLS: dict[str, tuple[int, ThreadPoolExecutor]] = {}  # name: (the process that made it, the pool)


def _thread_pool(name: str, workers: int) -> ThreadPoolExecutor:
    """A persistent thread pool of ``workers`` threads, made once per process and size: a forked
    worker (the local executors) inherits the parent's pool object but not its threads, so a pool
    from another process id is replaced instead of waited on forever."""
    key = f"{name}-{workers}"
    held = _POOLS.get(key)
    if held is None or held[0] != os.getpid():
        held = (os.getpid(), ThreadPoolExecutor(max_workers=workers, thread_name_prefix=f"raven-{name}"))
        _POOLS[key] = held
    return held[1]


def run_batched(
    twin: Twin,
    trials: list[tuple[Commands, Injection | None]],
    threads: int | None = None,
    settle_s: float = SETTLE_S,
    progress: Callable[[int], None] | None = None,
    start: list[tuple[np.ndarray, np.ndarray]] | None = None,
    history: list[np.ndarray] | None = None,
    engine: BatchedEngine | None = None,
) -> list[RawRun]:
    """Replay many trials of equal length through ``mujoco.rollout`` across threads.

    ``progress`` is called with the number of ticks (per trial) finished after each chunk (by
    the first group's thread when there are several, see ``BatchedEngine``).
    ``start`` continues earlier runs: per trial the full physics state and cable creep shift
    (``RawRun.final_state``, ``RawRun.creep``) to begin from instead of resting at the first
    command (pass ``settle_s=0`` with it). ``history`` gives, per continued trial, the desired
    poses (m, 7) logged before it, which a servo with a set-point delay is still acting on.
    ``engine``: reuse the model copies and MjData of earlier calls (see ``BatchedEngine``; built
    here when None, with ``threads``). Each trial's run is the same bits whatever the threads
    and whichever trials share its call.
    """
    if not trials:
        return []
    # each group recorded on its own thread, as it finishes (the record is a fifth of the Python)
    recorded = step_batched(twin, trials, threads, settle_s, progress, start, history, engine,
                            finish=lambda seg: record_segments(twin, [seg]))
    return [run for runs in recorded for run in runs]


def step_batched(
    twin: Twin,
    trials: list[tuple[Commands, Injection | None]],
    threads: int | None = None,
    settle_s: float = SETTLE_S,
    progress: Callable[[int], None] | None = None,
    start: list[tuple[np.ndarray, np.ndarray]] | None = None,
    history: list[np.ndarray] | None = None,
    engine: BatchedEngine | None = None,
    finish: Callable[[Segment], Any] | None = None,
    callback: Callable[[int, list[_Plan], np.ndarray], CallbackControls] | None = None,
) -> list[Any]:
    """``run_batched`` without the record: the stepped ticks of each of the engine's groups
    (``Segment``), for ``record_segments`` to turn into runs, at once or after later calls that
    continue them (twin.autonomous chains one call per 50 ms period and records once).
    The other arguments are ``run_batched``'s. ``finish``: applied to each group's segment on that
    group's thread; its results are returned in the segments' place. ``callback``: the controls come
    from the C callback, made per group by ``callback(k, plans, start states)`` (twin.autonomous's
    loop of periods in C; every trial then steps its own model copy).
    """
    if not twin.servo_in_engine:
        raise ValueError("run_batched needs a Twin built with servo_in_engine=True")
    if not trials:
        raise ValueError("step_batched: no trials")
    lengths = {c.n for c, _ in trials}
    if len(lengths) != 1:
        raise ValueError(f"run_batched needs trials of equal length, got lengths {sorted(lengths)} ticks")
    if engine is None:
        engine = BatchedEngine(twin, len(trials), threads)
    elif engine.twin is not twin or engine.n_trials != len(trials):
        raise ValueError(f"run_batched: the engine was built for {engine.n_trials} trials of another twin or count, "
                         f"got {len(trials)} trials")
    else:
        engine.reset()
    if history is not None and len(history) != len(trials):
        raise ValueError(f"run_batched: {len(history)} histories for {len(trials)} trials")
    delay = twin.params.gains.setpoint_delay_ticks
    plans = [_plan(c, inj, settle_s, delay, None if history is None else history[i]) for i, (c, inj) in enumerate(trials)]
    rig = twin.params.rig_spec
    if rig.state_filter and start is not None:
        raise ValueError(f"run_batched: continued runs on the filtered rig {rig.name!r} are not supported (the tool "
                         f"motors' filter history is not in the physics state); run it in one call")
    if start is not None and len(start) != len(trials):
        raise ValueError(f"run_batched: {len(start)} start states for {len(trials)} trials")
    if start is None:
        with _TWIN_LOCK:  # the twin's own MjData poses each trial (_TWIN_LOCK)
            states = []
            for c, _ in trials:
                twin.set_pose(c.jpos_d[0])
                states.append(twin.get_state())
        state0 = np.stack(states)
    else:
        state0 = np.stack([np.asarray(st, float) for st, _ in start])
    with _TWIN_LOCK:  # the shared model at rest length (creep lives in the copies); written only if not
        if not np.array_equal(twin.model.tendon_lengthspring[twin.tendon], twin.springlength0):
            twin.set_creep(np.zeros(7))
    if state0.shape[1] != twin.nstate:
        raise ValueError(f"run_batched: start states have {state0.shape[1]} values, the model's state has {twin.nstate}")
    creep = np.zeros((len(trials), 7)) if start is None else np.stack([np.asarray(cr, float) for _, cr in start])
    # one chunk length for every group (it sets where the rollouts restart, hence the solver's warm start)
    creeping, chunk = rollout_chunk(twin, creep)
    models = engine.copies() if creeping or callback is not None else None
    quantised = bool(twin.servo_quantised.any())

    def group(k: int) -> Any:
        idx = engine.groups[k]
        sub = [plans[i] for i in idx]
        seg = _step_group(twin, engine, k, sub, state0[idx], creep[idx].copy(),
                          None if models is None else [models[i] for i in idx], chunk, start is not None,
                          progress if k == 0 else None, int(idx[0]),
                          None if callback is None else callback(k, sub, state0[idx]), creeping)
        return seg if finish is None else finish(seg)

    with engine_servo.installed() if quantised else contextlib.nullcontext():
        if len(engine.groups) == 1:
            return [group(0)]
        jobs = [_thread_pool("groups", len(engine.groups)).submit(group, k) for k in range(len(engine.groups))]
        futures.wait(jobs)  # every group done before any error is raised (the engine's data is theirs till then)
        return [job.result() for job in jobs]


def rollout_chunk(twin: Twin, creep: np.ndarray) -> tuple[bool, int]:
    """Whether the cables creep (a nonzero creep rate, or a start ``creep`` (m, 7) m already
    nonzero) and the ticks per rollout: the creep law's update period where they do, else
    ``BATCH_CHUNK_S`` (bounded memory)."""
    creeping = bool(np.asarray(twin.params.creep.rate).any()) or bool(np.any(creep))
    return creeping, int(round((twin.params.creep.update_period if creeping else BATCH_CHUNK_S) / TICK))


def _timed_rollout(engine: BatchedEngine, k: int, models: mujoco.MjModel | list[mujoco.MjModel],
                   datas: list[mujoco.MjData], state0: np.ndarray, control: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Group ``k``'s rollout of one chunk (states, sensor data), its wall time added to ``engine.rollout_s``."""
    t = time.perf_counter()
    out = engine.rollouts[k].rollout(models, datas, state0, control)
    engine.rollout_s[k] += time.perf_counter() - t
    return out


@dataclass(frozen=True)
class CallbackControls:
    """A group's controls made by the C callback while the rollout steps (twin.autonomous's loop
    of periods in C) instead of precomputed: the rollout's input (m, n, nu: the injected torque on
    the plain motors, zeros elsewhere, which the callback overwrites), the buffer the callback
    writes each tick's controls into (m, n, nu), the callback's registrations (``structs``, see
    twin.engine_servo.registered), the ticks of the call at which the rollouts start and end
    (``bounds``, 0 to n: they replace the engine's chunk grid, so a caller can keep them on its
    session's clock) and those among them after which ``on_break`` is called (a snapshot)."""

    control: np.ndarray
    ctrl: np.ndarray
    structs: list[Any]
    bounds: tuple[int, ...]
    breaks: tuple[int, ...] = ()
    #: called at each break with the call tick, the physics states (m, nstate) and the creep (m, 7) there
    on_break: Callable[[int, np.ndarray, np.ndarray], None] | None = None


def _step_group(twin: Twin, engine: BatchedEngine, k: int, plans: list[_Plan], state0: np.ndarray, creep: np.ndarray,
               models: list[mujoco.MjModel] | None, chunk: int, continued: bool,
               progress: Callable[[int], None] | None, first_trial: int,
               callback: CallbackControls | None, creeping: bool) -> Segment:
    """step_batched's chunk loop for the trials of ``engine.groups[k]``, on the calling thread.
    ``models``: the group's model copies (None: the shared model);
    ``continued``: the trials start from ``start`` states; ``first_trial``: the group's first
    trial's index in the call (for the error message); ``callback``: the controls come from the
    C callback (``CallbackControls``; ``models`` then holds the registered copies); ``creeping``:
    the creep law runs after each rollout."""
    model, sub = twin.model, twin.substeps
    rig, gains = twin.params.rig_spec, twin.params.servo_gains
    stacked = _Stacked.of(plans)
    m = len(plans)
    act0 = 1 + model.nq + model.nv  # FULLPHYSICS: time, qpos, qvel, act, ...
    if not continued:
        for j in np.flatnonzero(twin.filter_act >= 0):
            # the filter starts at rest on the first encoder reading, as twin.rig.StateFilter does
            first = quantise_motor(state0[:, 1 + twin.qpos_rotor[j]])
            state0[:, act0 + twin.filter_act[j] : act0 + twin.filter_act[j] + FILTER_STATE] = first[:, None]
    integral0 = np.where(twin.integral_act >= 0, state0[:, act0 + np.maximum(twin.integral_act, 0)], 0.0)
    # the rotor angles one tick before the start state, stepped back by its velocity
    stepped_back = state0[:, 1 + twin.qpos_rotor] - TICK * state0[:, 1 + model.nq + twin.dof_rotor]
    before0 = quantise_motor(stepped_back)
    if models is not None:
        for i, mc in enumerate(models):
            mc.tendon_lengthspring[twin.tendon] = twin.springlength0 + creep[i][:, None]
        lengths = np.empty((m, len(twin.tendon)))
        stiffness = model.tendon_stiffness[twin.tendon]  # the copies' (only their rest lengths change)
    datas, scratch, force_adr = engine.datas[k], engine.scratch[k], engine.force_adr
    stepped = model if models is None else models
    t_init = state0[:, 0].copy()
    n_all = len(plans[0].time)
    qadr = 1 + np.concatenate([twin.qpos_link, twin.qpos_rotor])
    q = np.empty((m, n_all, 14))
    f_servo = np.empty((m, n_all, 7))
    f_motor = np.empty((m, n_all, 7))
    bounds = list(callback.bounds) if callback else sorted({*range(0, n_all, chunk), n_all})
    if callback is not None:
        ctrls = callback.ctrl  # written by the callback tick by tick as the rollouts step
        registration: Any = engine_servo.registered(callback.structs)
    else:
        ctrls = np.empty((m, n_all, model.nu))
        registration = contextlib.nullcontext()
        gravity = _ChunkedGravity(stacked.setpoint, rig, min(n_all, chunk))
        ctrls[:, :chunk] = _servo_controls(twin, stacked, gravity.chunk(0, min(n_all, chunk)), gains, 0, min(n_all, chunk))
    # one group on a machine with a core free (one thread asked for): the next chunk's controls are
    # computed while a rollout thread steps this one, so this Python overlaps the physics; with
    # every core stepping a group of its own, a thread more slowed the rollouts by more than the
    # Python it hid (measured, docs/benchmarks.md)
    overlap = callback is None and len(engine.groups) == 1 and len(datas) < cores_available()
    source = ctrls if callback is None else callback.control  # the rollouts' control input
    with registration:  # the callback's trials, while their rollouts step
        for j, (first, stop) in enumerate(itertools.pairwise(bounds)):
            nxt = bounds[j + 2] if stop < n_all else n_all
            control = source[:, first:stop] if sub == 1 else np.repeat(source[:, first:stop], sub, axis=1)
            if overlap and stop < n_all:
                job = _thread_pool("rollout", 1).submit(_timed_rollout, engine, k, stepped, datas, state0, control)
                ctrls[:, stop:nxt] = _servo_controls(twin, stacked, gravity.chunk(stop, nxt), gains, stop, nxt)  # type: ignore[union-attr]
                state, sens = job.result()
            else:
                state, sens = _timed_rollout(engine, k, stepped, datas, state0, control)
                if stop < n_all and callback is None:
                    ctrls[:, stop:nxt] = _servo_controls(twin, stacked, gravity.chunk(stop, nxt), gains, stop, nxt)  # type: ignore[union-attr]
            q[:, first] = state0[:, qadr]
            q[:, first + 1 : stop] = state[:, sub - 1 : -1 : sub][:, : stop - first - 1, qadr]
            f_servo[:, first:stop] = sens[:, ::sub][:, :, force_adr["servo"]]
            f_motor[:, first:stop] = sens[:, ::sub][:, :, force_adr["motor"]]
            state0 = state[:, -1].copy()
            expected = t_init[:, None] + (first * sub + 1 + np.arange(state.shape[1])) * model.opt.timestep
            bad = ~np.isfinite(state).all(axis=2) | (np.abs(state[:, :, 0] - expected) > 1e-6)
            if bad.any():
                trial, step = np.argwhere(bad)[0]
                raise SimulationError(
                    f"batched replay: trial {first_trial + trial} diverged (NaN state or a MuJoCo reset, unstable "
                    f"simulation) at t = {plans[trial].time[first] + (step + 1) * model.opt.timestep:.4f} s of the run"
                )
            if progress is not None:
                progress(stop - first)
            if creeping:
                # each trial's cable lengths at the chunk's end from its own copy (the start of MuJoCo's
                # mj_fwdPosition, up to the tendons: the rest of it, inertia, contacts and constraints, the
                # law does not read), then the creep law for all trials at once (elementwise: each trial's bits)
                for i in range(m):
                    mujoco.mj_setState(models[i], scratch, state0[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
                    mujoco.mj_kinematics(models[i], scratch)
                    mujoco.mj_comPos(models[i], scratch)
                    mujoco.mj_tendon(models[i], scratch)
                    lengths[i] = scratch.ten_length[twin.tendon]
                band = twin.springlength0 + creep[:, :, None]  # what each copy's rest lengths hold
                creep += twin.params.creep.elongation_rate(_spring_tension(lengths, band, stiffness)) * (stop - first) * TICK
                for i in range(m):
                    models[i].tendon_lengthspring[twin.tendon] = twin.springlength0 + creep[i][:, None]
            if callback is not None and callback.on_break is not None and stop in callback.breaks:
                callback.on_break(stop, state0, creep)
    return Segment(plans, stacked.torque, q, f_servo + f_motor, ctrls, before0, stepped_back, integral0, continued,
                    state0, creep)


@dataclass(frozen=True)
class Segment:
    """The ticks one call stepped for a group of m trials (n ticks each, the settle included),
    before the software record: their plans and injected torque (m, n, 7), the positions (m, n,
    14: links then rotors, at the start of each tick), the torque written (m, n, 7), the controls
    (m, n, nu); at the call's start the quantised rotor angle one tick earlier, that angle
    unquantised and the integrals (m, 7 each; ``continued``: from a start state); at its end the
    physics state (m, nstate) and the creep (m, 7)."""

    plans: list[_Plan]
    torque: np.ndarray
    q: np.ndarray
    tau_written: np.ndarray
    ctrls: np.ndarray
    before0: np.ndarray
    stepped_back: np.ndarray
    integral0: np.ndarray
    continued: bool
    state: np.ndarray
    creep: np.ndarray

    @property
    def settle(self) -> int:
        return self.plans[0].settle  # equal lengths and one settle_s: one settle for all


def record_segments(twin: Twin, segments: list[Segment]) -> list[RawRun]:
    """The runs of one group's consecutive segments (each continuing the one before; the first
    may carry a settle hold), one per trial, time 0 at the first segment's first kept tick: the
    bits ``twin.autonomous.concat_runs`` makes of the runs recorded call by call, computed in one
    pass over all the ticks (the software record restarts at each segment where the calls did)."""
    rig, gains = twin.params.rig_spec, twin.params.servo_gains
    first = segments[0]
    cat = (lambda f: getattr(first, f)) if len(segments) == 1 else (
        lambda f: np.concatenate([getattr(g, f) for g in segments], axis=1))
    tau_w, q, ctrls = cat("tau_written"), cat("q"), cat("ctrls")
    tau_c = tau_w - cat("torque")  # the motor actuators carry B and the PID servos' feed-forward
    starts = np.cumsum([0] + [g.q.shape[1] for g in segments[:-1]])
    mpos_sw, tau_law = _software_record(twin, rig, gains, q[:, :, 7:], ctrls, tau_c, [g.before0 for g in segments],
                                        [g.integral0 for g in segments], starts)
    dac_cmd = software_dac(rig, tau_law).astype(np.int64)
    settle = first.settle
    keep = slice(settle, None)
    dac = np.round(tau_w[:, keep] / NM_PER_COUNT).astype(np.int64)
    # the tick before the first kept one: the settle's last, or the start state stepped back one
    # tick by its velocity (what before0 quantises; a run from rest without a settle has none)
    before = q[:, settle - 1, 7:] if settle else (first.stepped_back if first.continued else None)
    # every trial's ticks are on one clock (equal lengths, one settle): each segment's times on the
    # first's, as concat_runs shifts them (offset ticks x TICK), the settle included (an e-stop may trip in it)
    offsets = [0] + [int(o) for o in np.cumsum([g.q.shape[1] - g.settle for g in segments[:-1]])]
    clock = first.plans[0].time if len(segments) == 1 else np.concatenate(
        [g.plans[0].time + o * TICK for g, o in zip(segments, offsets)])
    jpos_d = np.concatenate([np.stack([p.jpos_d[g.settle:] for p in g.plans]) for g in segments], axis=1)
    tripped = estop_tripped(rig, tau_law)
    last, n_all = segments[-1], sum(g.q.shape[1] for g in segments)
    return [RawRun(clock[keep].copy(), q[i, keep, :7], q[i, keep, 7:], jpos_d[i], tau_c[i, keep], tau_w[i, keep], dac[i],
                   last.creep[i].copy(), last.state[i].copy(), tau_law[i, keep], dac_cmd[i, keep], mpos_sw[i, keep],
                   rig.name, _first_estop(clock, tripped[i]), twin.params.sensor,
                   n_all, None if before is None else before[i].copy())
            for i in range(len(first.plans))]


def _first_estop(time: np.ndarray, tripped: np.ndarray) -> float | None:
    """Run time (s) of the first tick whose command trips the rig's e-stop (``tripped``: per tick,
    twin.control.estop_tripped of the float law), None if none."""
    return float(time[int(np.argmax(tripped))]) if tripped.any() else None


def _software_record(twin: Twin, rig: Rig, gains: ServoGains, q_rotor: np.ndarray, ctrl: np.ndarray, tau_ctrl: np.ndarray,
                     before: list[np.ndarray], integral0: list[np.ndarray],
                     starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What the software read and computed each tick of m batched trials (n ticks incl. the
    settle): the motor angle estimate (rad) and the float law (capstan Nm), each (m, n, 7). The
    callback servos' law is recomputed from the rotor angles with the callback's own arithmetic
    (bit for bit without the filter; with it to the last bits, since the callback's filter history
    passes through an activation); the other motors' is their actuators' torque without the
    injection. The ticks are the segments of consecutive calls, each from ``starts`` (its first
    tick); per segment ``before``: (m, 7) the encoder angle one tick before its first (from its
    start state's velocity) and ``integral0``: (m, 7) each integral at its start (motor rad s),
    where the call's own record began. All trials in one pass of elementwise arithmetic (a
    cumulative sum along each segment's ticks): each trial's record is the bits a pass of its
    own, call by call, would give."""
    raw = quantise_motor(q_rotor)
    if rig.state_filter and len(starts) > 1:
        raise ValueError(f"continued runs on the filtered rig {rig.name!r} are not supported")
    mpos = np.stack([lowpass(r) for r in raw]) if rig.state_filter else raw
    tau_law = tau_ctrl.copy()
    quant = np.flatnonzero(twin.servo_quantised)
    if len(quant):
        kp, kd, ki = np.asarray(gains.kp)[quant], np.asarray(gains.kd)[quant], np.asarray(gains.ki)[quant]
        m = mpos[:, :, quant]
        first = m[:, :1] if rig.state_filter else before[0][:, None, quant]
        diff = np.diff(np.concatenate([first, m], axis=1), axis=1)
        for lo, b in zip(starts[1:], before[1:]):  # each later segment differences from its own start
            diff[:, lo] = m[:, lo] - b[:, quant]
        u = ctrl[:, :, twin.act_servo[quant]]
        law = u - kp * m - kd * diff / TICK
        integ = twin.servo_integral[quant]
        if integ.any():
            err = u[:, :, integ] - m[:, :, integ]
            total = np.empty_like(err)
            for lo, hi, i0 in zip(starts, [*starts[1:], err.shape[1]], integral0):
                total[:, lo:hi] = np.cumsum(np.concatenate([i0[:, quant][:, None, integ], err[:, lo:hi] * TICK], axis=1),
                                            axis=1)[:, 1:]
            extra = ctrl[:, :, twin.act_extra[quant][integ]]  # feed-forward and C-loop's derivative term
            law[:, :, integ] = kp[integ] * err - kd[integ] * diff[:, :, integ] / TICK + ki[integ] * total + extra
        tau_law[:, :, quant] = law
    return mpos, tau_law
