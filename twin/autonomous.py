"""Autonomous mode: a task-level controller that closes a loop on the REPORTED telemetry.

In teleoperation the surgeon's hand is the outer loop and a telemetry edit (point C) never
reaches the arm. In autonomous mode a controller follows a Cartesian tip path and corrects the
desired joints ``jpos_d`` from the pose the log reports, so a corrupted reported pose becomes
physical motion of the arm.

The controller. The target tip path is the forward kinematics of a set of joint set points
(``Commands``: for campaign sessions the same generators' paths, for ``simulate --mode
autonomous`` by default the real teleoperated tool path of the vendored recording,
twin.commands.uiuc_teleop); those set points are also its feed-forward. Every
``CORRECTION_ROWS`` log rows (one detector frame: every 5th row, 50 ms at the twin's 100
rows/s) at absolute ticks that are multiples of the period, it reads the reported joints as the
log shows them at that tick (the 4000-cpr motor encoders through the rigid coupling, after
``Injection.edit_log``: a C or C-loop edit is in them), takes the tip error
e = p*(t) - FK(reported J1-J3, tool joints at their set points: the tool's own servos hold its
joints, the controller positions the tool) and adds ``GAIN_PER_S * period * sat(J^-1 e)`` to its
integral correction of J1-J3 (J: the 3x3 positioning block of the tip Jacobian at the reported
pose; sat: the anti-windup ``ERROR_LIMIT``). The new
correction is reached linearly over the next period (a set-point interpolator: the servo's
velocity feed-forward sees no step), and the commanded joints are saturated at the software
limits as the RAVEN software does. Under an observation edit of d on a joint the controller
drives the reported pose back onto the path, so the true joint moves by -d.

Why this rate and gain: the detector frame is the slowest rate at which the controller still
sees every frame a detector sees (and the Python engine's continued calls, one per period,
affordable for procedure hours); GAIN_PER_S = 6 /s (0.3 of the error per 50 ms) gives an
integral loop that settles well under a second with the servo's own lag inside it. Measured by
``python -m experiments.cli.autonomous_step`` (a C step of 1 deg on J1 at 500 g on the uiuc-teleop path):
see ``step_response``; tests/test_autonomous.py holds the settling time under 1 s and the clean
tracking error small.

Simulation, two engines (``AUTO_ENGINES``): ``c``, the default, runs the controller and each
tick's servo input in twin.engine_servo's C callback, so one rollout spans many periods
(``_run_group_c``); ``python`` makes consecutive continued ``twin.replay.run_batched`` calls, one
per period (start state, cable creep, desired-pose history carried), every trial of a batch in the
same call: the reference, and the legacy rig's engine. Limitation: the ``noise`` pattern is not
supported (it is defined over a trial's whole corrupted span, and a continued run, the Python
engine's periods or a session's cuts on either engine, would redraw it).
"""

from __future__ import annotations

import ctypes
import dataclasses
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from twin.commands import Commands
from twin.control import TICK
from twin.engine_servo import AutoTrial
from twin.injection import CONSISTENT_POINTS, OBSERVATION_POINTS, Injection, nominal_magnitude
from twin.kinematics import (
    CONTROLLER_LINK_COM,
    CONTROLLER_LINK_MASS,
    DH_ROWS,
    LOWER,
    MM_PER_M,
    UPPER,
    frames,
    point_jacobian,
    tip_position,
)
from twin.model import Twin
from twin.replay import (
    SETTLE_S,
    BatchedEngine,
    CallbackControls,
    RawRun,
    Segment,
    first_loop_rate,
    injected,
    record_segments,
    rollout_chunk,
    step_batched,
)
from twin.telemetry import Telemetry
from twin.timebase import DECIMATION, twin_log_rate
from twin.transmission import (
    COUPLING,
    COUPLING_INV,
    GEARBOX,
    MOTOR_ENCODER_CPR,
    N_JOINTS,
    TRANSMISSION,
    joints_to_motors,
    motors_to_joints,
    quantise_motor,
)

if TYPE_CHECKING:
    from twin.params import TwinParams
    from twin.trial import TrialResult

#: The twin's two modes of operation: the surgeon in the loop, or the task-level controller.
MODES: tuple[str, ...] = ("teleoperation", "autonomous")
#: Log rows per correction: one detector frame (twin.timebase.DECIMATION rows).
CORRECTION_ROWS = DECIMATION
#: Integral gain of the tip-error correction, 1/s (0.3 of the error per 50 ms period).
GAIN_PER_S = 6.0
#: Anti-windup: the joint-space error the integrator takes is saturated at this, per joint
#: (0.5 deg on J1, J2; 0.5 mm on J3), so the correction moves at most GAIN_PER_S x this
#: (3 deg/s, 3 mm/s). Without it the integrator winds up on the fast moves of surgeon paths,
#: where the servo saturates and lags by up to 11 deg, and oscillates (tip errors > 100 mm).
ERROR_LIMIT = np.array([np.radians(0.5), np.radians(0.5), 0.5e-3])
#: Corrected joints: the positioning joints J1-J3 (the tip position is theirs).
CORRECTED = 3
#: The engines of autonomous mode's loop of periods: ``c`` (the default), the controller and the
#: period's controls in twin.engine_servo's callback, one rollout spanning many periods
#: (``_run_group_c``), and ``python``, a continued run_batched call per period with the controller
#: in numpy (the engine before issue 21 item 4, kept as the reference the C engine is tested
#: against, and for the legacy rig's PID plugin, which the C engine does not drive).
AUTO_ENGINES: tuple[str, ...] = ("python", "c")


def correction_ticks(rate_hz: float) -> int:
    """1 kHz ticks per correction period at a log of ``rate_hz`` rows/s (CORRECTION_ROWS rows)."""
    r = float(rate_hz)
    if not np.isfinite(r) or r <= 0:
        raise ValueError(f"autonomous mode: log rate must be a positive number of rows/s, got {rate_hz!r}")
    ticks = int(round(CORRECTION_ROWS / r / TICK))
    if ticks < 1:
        raise ValueError(f"autonomous mode: {CORRECTION_ROWS} rows at {r} rows/s is shorter than one 1 ms tick")
    return ticks


def c_engine_drives(twin: Twin) -> bool:
    """Whether the C engine can run autonomous mode on ``twin``: every motor on the quantised
    callback servo (not the legacy rig's PID plugin, nor sub-stepped physics)."""
    return bool(twin.servo_quantised.all()) and not bool(twin.servo_is_pid.any())


def default_engine(twin: Twin) -> str:
    """The engine autonomous mode runs on ``twin`` by default: ``c`` where it drives the build
    (``c_engine_drives``), else ``python`` (the legacy rig)."""
    return "c" if c_engine_drives(twin) else "python"


def check_mode(mode: str) -> str:
    """``mode`` if it is one of MODES, else a ValueError naming them."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r}: expected one of {', '.join(MODES)}")
    return mode


@dataclass(frozen=True)
class AutoState:
    """Where a run stands at a tick: the physics state and cable creep (run_batched's ``start``),
    the logged desired poses before it (``history``, (k, 7)), and the controller's correction of
    J1-J3 for the present period, from ``u_from`` (at the period's start) to ``u_to`` (at its end)."""

    physics: np.ndarray
    creep: np.ndarray
    history: np.ndarray
    u_from: np.ndarray
    u_to: np.ndarray


@dataclass(frozen=True)
class ContinuedRun:
    """One trial's run (``raw``, time 0 at its first tick), its state at the end and at each
    requested snapshot tick (trial-local), and the correction applied per tick (n, 3)."""

    raw: RawRun
    state: AutoState
    snapshots: dict[int, AutoState]
    correction: np.ndarray


def concat_runs(runs: Sequence[RawRun], offsets_ticks: Sequence[int]) -> RawRun:
    """One RawRun of consecutive continued runs, the k-th starting ``offsets_ticks[k]`` ticks
    after the first (their times shifted accordingly)."""
    fields = ("q_link", "q_rotor", "jpos_d", "tau_ctrl", "tau_written", "dac", "tau_law", "dac_cmd", "mpos_sw")
    cat = {f: None if getattr(runs[0], f) is None else np.concatenate([getattr(r, f) for r in runs]) for f in fields}
    t = np.concatenate([r.time + o * TICK for r, o in zip(runs, offsets_ticks)])
    estops = [r.estop_s + o * TICK for r, o in zip(runs, offsets_ticks) if r.estop_s is not None]
    return RawRun(time=t, **cat, creep=runs[-1].creep, final_state=runs[-1].final_state, rig=runs[0].rig,
                  estop_s=estops[0] if estops else None, sensor=runs[0].sensor, ticks=sum(r.ticks for r in runs),
                  q_rotor_before=runs[0].q_rotor_before)


@dataclass(frozen=True)
class Shifted:
    """An injection seen on a clock that starts ``seconds`` later (a continued chunk's own time),
    for twin.replay's plan, which reads only ``point`` and ``joint_offsets``: unlike an onset
    moved back, it stays right after the onset (a ramp half-way keeps its value)."""

    base: Injection
    seconds: float

    @property
    def point(self) -> str:
        return self.base.point

    @property
    def pattern(self) -> str:
        return self.base.pattern

    def joint_offsets(self, time: np.ndarray) -> np.ndarray:
        """The base injection at ``time + seconds`` (times < 0, a settle hold, stay before it)."""
        t = np.asarray(time, float)
        return self.base.joint_offsets(np.where(t >= 0, t + self.seconds, -1.0))

    def offsets_before_start(self) -> np.ndarray:
        """The base injection one tick before this clock's 0 (7,): the earlier call's last tick's offsets."""
        return self.base.joint_offsets(np.array([self.seconds - TICK]))[0]

    def edit_log(self, tel: Telemetry) -> Telemetry:
        """The base injection's edit of ``tel`` stamped on the later clock."""
        edited = self.base.edit_log(replace(tel, time=tel.time + self.seconds))
        return replace(edited, time=tel.time)


def shifted(inj: Injection | Shifted | None, seconds: float) -> Injection | None:
    """``inj`` on a clock that starts ``seconds`` later (see ``Shifted``; None stays None)."""
    if inj is None or seconds == 0:
        return inj  # type: ignore[return-value]
    if isinstance(inj, Shifted):
        return Shifted(inj.base, inj.seconds + seconds)  # type: ignore[return-value]
    return Shifted(inj, seconds)  # type: ignore[return-value]


def reported_joints(twin: Twin, physics: np.ndarray, injection: Injection | None, t: float) -> np.ndarray:
    """The joints (n, 7) the log reports at trial time ``t`` (s) for full physics states
    (n, nstate): the quantised motor encoders through the rigid coupling, then
    ``Injection.edit_log`` (one home of what an observation attack writes)."""
    mpos = quantise_motor(physics[:, 1 + twin.qpos_rotor])
    jpos = motors_to_joints(mpos)
    if injection is None:
        return jpos
    z = np.zeros((1, N_JOINTS))
    z3 = np.zeros((1, 3))
    out = []
    for m, q in zip(mpos, jpos):  # one log row per state, at time t (the channels an edit may read)
        tel = Telemetry(np.array([t]), q[None], z, m[None], z, z, z, z, z, z3, tip_position(q[None]))
        out.append(injection.edit_log(tel).jpos[0])
    return np.array(out)


def _reported_all(twin: Twin, physics: np.ndarray, trials: Sequence[tuple[Commands, Injection | None]],
                  t: float) -> np.ndarray:
    """``reported_joints`` of each trial's state (m, nstate) under its own injection, (m, 7):
    the trials whose injection leaves the reported joints alone (none, or a point off the
    observation path: ``Injection.edit_log`` returns their log as given) in one stacked pass (one
    (1, 7) x (7, 7) product each, the bits of a call of their own), the others one call each."""
    out = np.empty((len(trials), N_JOINTS))
    edits = [inj is not None and inj.point in OBSERVATION_POINTS for _, inj in trials]
    plain = [i for i, e in enumerate(edits) if not e]
    if plain:
        out[plain] = motors_to_joints(quantise_motor(physics[plain][:, None, 1 + twin.qpos_rotor]))[:, 0]
    for i, (_, inj) in enumerate(trials):
        if edits[i]:
            out[i] = reported_joints(twin, physics[i:i + 1], inj, t)[0]
    return out


def _correction_step(q_rep: np.ndarray, target_tip: np.ndarray, period_s: float) -> np.ndarray:
    """Integral increment (n, 3) of J1-J3 for reported poses (n, 7) and target tips (n, 3) m."""
    f = frames(q_rep)  # once for the tip and its Jacobian (tip_position, tip_jacobian)
    err = target_tip - f[..., 5, :3, 3]
    jac = point_jacobian(q_rep, 6, np.zeros(3), f=f)[:, :, :CORRECTED]
    dq = np.linalg.solve(jac, err[:, :, None])[:, :, 0]
    return GAIN_PER_S * period_s * np.clip(dq, -ERROR_LIMIT, ERROR_LIMIT)


def run_continued(
    twin: Twin,
    mode: str,
    trials: Sequence[tuple[Commands, Injection | None]],
    rate_hz: float,
    start: Sequence[AutoState] | None = None,
    tick0: Sequence[int] | int = 0,
    snapshots: Sequence[int] = (),
    threads: int | None = None,
    progress: Callable[[int], None] | None = None,
    engine: str | None = None,
) -> list[ContinuedRun]:
    """Run trials of equal length in ``mode``, each from its ``start`` state (None: at rest at
    its first command, after the settle hold) or continued from an earlier run's ``state``.

    Per trial: the path (``Commands``: the teleoperated set points, or in autonomous mode the
    target path's joint set points and feed-forward) and an injection on the trial's own clock
    (time 0 at its first tick). ``tick0`` is each trial's first tick counted from its session's
    start (the controller corrects at multiples of ``correction_ticks(rate_hz)`` of it).
    ``snapshots``: trial-local ticks (0 < k < n) at which to keep the state. Teleoperation is one
    run_batched call; autonomous mode one per correction period, trials sharing a phase batched
    (``engine="python"``), or with ``engine="c"`` (``AUTO_ENGINES``) the correction and the period's
    controls in the C callback, one rollout spanning many periods (``_run_group_c``; None:
    ``default_engine``).
    """
    check_mode(mode)
    engine = default_engine(twin) if engine is None else engine
    if engine not in AUTO_ENGINES:
        raise ValueError(f"autonomous engine {engine!r}: expected one of {', '.join(AUTO_ENGINES)}")
    if not trials:
        return []
    n = {c.n for c, _ in trials}
    if len(n) != 1:
        raise ValueError(f"run_continued: trials of equal length needed, got {sorted(n)} ticks")
    n_ticks = n.pop()
    ticks0 = [int(tick0)] * len(trials) if np.isscalar(tick0) else [int(t) for t in tick0]  # type: ignore[arg-type]
    if len(ticks0) != len(trials) or (start is not None and len(start) != len(trials)):
        raise ValueError(f"run_continued: {len(trials)} trials, {len(ticks0)} first ticks, "
                         f"{'no' if start is None else len(start)} start states")
    snaps = sorted({int(k) for k in snapshots})
    if any(not 0 < k < n_ticks for k in snaps):
        raise ValueError(f"run_continued: snapshot ticks must be inside the trial (0 < k < {n_ticks}), got {snaps}")
    for _c, inj in trials:
        if mode == "autonomous" and inj is not None and inj.pattern == "noise":
            raise ValueError("autonomous mode does not support the noise pattern: it is defined over a trial's whole "
                             "corrupted span, and the continued runs of the controller would redraw it every period")
    period = correction_ticks(rate_hz)
    in_c = engine == "c" and mode == "autonomous"
    # the C engine's rollouts end on its session's grid of chunks (twin.replay.rollout_chunk)
    chunk = rollout_chunk(twin, np.array([s.creep for s in start or []]))[1] if in_c else 1
    if mode == "teleoperation":
        groups = [list(range(len(trials)))]
    else:
        phases: dict[tuple[int, int], list[int]] = {}
        for i, t in enumerate(ticks0):
            phases.setdefault((t % period, t % chunk), []).append(i)
        groups = list(phases.values())
    out: list[ContinuedRun | None] = [None] * len(trials)
    for g in groups:
        sub = [trials[i] for i in g]
        st = None if start is None else [start[i] for i in g]
        if in_c:
            runs = _run_group_c(twin, sub, st, ticks0[g[0]], period, chunk, snaps, n_ticks, threads,
                                progress if g is groups[0] else None)
        else:
            runs = _run_group(twin, mode, sub, st, ticks0[g[0]] % period, period, snaps, n_ticks, threads,
                              progress if g is groups[0] else None)
        for i, r in zip(g, runs):
            out[i] = r
    return out  # type: ignore[return-value]


def _chunk_commands(q: np.ndarray, source: str) -> Commands:
    """Commands of one chunk. A chunk may be a single tick (a snapshot or a continued start one
    tick before a correction instant: the campaign's pieces start one tick before a frame's row);
    ``Commands`` asks for two or more as a guard against empty input, so a single tick, already
    saturated at the software limits, is built without that check (run_batched plans any length)."""
    if len(q) >= 2:
        return Commands(q, source)
    if q.shape != (1, N_JOINTS) or not np.all(np.isfinite(q)):
        raise ValueError(f"commands ({source}): expected one finite pose of {N_JOINTS} joints, got {q.shape}")
    out = object.__new__(Commands)
    object.__setattr__(out, "jpos_d", q)
    object.__setattr__(out, "source", source)
    return out


def _run_group(twin: Twin, mode: str, trials: Sequence[tuple[Commands, Injection | None]],
               start: Sequence[AutoState] | None, phase: int, period: int, snaps: list[int], n_ticks: int,
               threads: int | None, progress: Callable[[int], None] | None) -> list[ContinuedRun]:
    delay = twin.params.gains.setpoint_delay_ticks
    m = len(trials)
    auto = mode == "autonomous"
    if auto:
        first = (period - phase) % period
        bounds = sorted({0, n_ticks, *snaps, *range(first, n_ticks, period)})
    else:
        bounds = sorted({0, n_ticks, *snaps})
    zero3 = np.zeros((m, CORRECTED))
    if start is None:
        physics, creep, hist = None, None, None
        u_from, u_to = zero3.copy(), zero3.copy()
    else:
        physics = np.stack([s.physics for s in start])
        creep = np.stack([s.creep for s in start])
        hist = [s.history for s in start]
        u_from = np.stack([s.u_from for s in start]).astype(float)
        u_to = np.stack([s.u_to for s in start]).astype(float)
    paths = np.stack([c.jpos_d for c, _ in trials])  # (m, n, 7)
    period_s = period * TICK
    # one call per period: its model copies and MjData are reused; its trials on one rollout over the
    # threads (measured, docs/benchmarks.md: a chain per thread, or a group per thread in each call, cost
    # more, the per-period Python of the chains contending for the interpreter)
    engine = BatchedEngine(twin, m, threads, split=not auto)
    pieces: list[list[Segment]] = [[] for _ in engine.groups]  # per engine group, its calls' stepped ticks
    corr: list[list[np.ndarray]] = [[] for _ in range(m)]
    keep: dict[int, list[AutoState]] = {}
    # the target tips at every correction instant, in one kinematics call (row by row the same arithmetic)
    instants = [a for a in bounds[:-1] if auto and (phase + a) % period == 0]
    targets = dict(zip(instants, np.swapaxes(tip_position(paths[:, instants]), 0, 1))) if instants else {}
    for a, b in itertools.pairwise(bounds):
        if auto and physics is not None and (phase + a) % period == 0:
            q_rep = _reported_all(twin, physics, trials, a * TICK)
            q_rep[:, CORRECTED:] = paths[:, a, CORRECTED:]  # the tool joints at their set points (not its task)
            u_from = u_to
            u_to = u_to + _correction_step(q_rep, targets[a], period_s)
        local = (phase + np.arange(a, b)) % period
        frac = (local / period)[None, :, None]
        u = u_from[:, None, :] + (u_to - u_from)[:, None, :] * frac  # (m, b - a, 3)
        chunk = []
        q_all = paths[:, a:b].copy()
        if auto:
            q_all[:, :, :CORRECTED] += u
            q_all = np.clip(q_all, LOWER, UPPER)
        for i, (c, inj) in enumerate(trials):
            chunk.append((_chunk_commands(q_all[i], f"{c.source}[{a}:{b}]"), shifted(inj, a * TICK)))
            corr[i].append(u[i] if auto else np.zeros((b - a, CORRECTED)))
        fresh = physics is None
        segs = step_batched(twin, chunk, threads=threads, settle_s=SETTLE_S if fresh else 0.0,
                            start=None if fresh else list(zip(physics, creep)),
                            history=None if fresh else hist, engine=engine)
        physics = np.concatenate([g.state for g in segs])
        creep = np.concatenate([g.creep for g in segs])
        logged = [p.jpos_d[g.settle:] for g in segs for p in g.plans]
        hist = [(j if h is None else np.vstack([h, j]))[-(delay + 1):] for j, h in zip(logged, hist or [None] * m)]
        for k, g in enumerate(segs):
            pieces[k].append(g)
        if b in snaps:  # mid-period, the period's end points are kept: a continued run interpolates on
            keep[b] = [AutoState(physics[i].copy(), creep[i].copy(), hist[i].copy(), u_from[i].copy(), u_to[i].copy())
                       for i in range(m)]
        if progress is not None:
            progress(b - a)
    raws = [run for chain in pieces for run in record_segments(twin, chain)]  # the engine's groups in trial order
    out = []
    for i in range(m):
        raw = raws[i]
        state = AutoState(physics[i].copy(), creep[i].copy(), hist[i].copy(), u_from[i].copy(), u_to[i].copy())
        out.append(ContinuedRun(raw, state, {k: v[i] for k, v in keep.items()}, np.concatenate(corr[i])))
    return out


def _auto_struct(twin: Twin, model: mujoco.MjModel, arrays: dict[str, np.ndarray], n: int, settle: int, phase: int,
                 period: int, fresh: bool, obs_kind: int, t0: float, u_from: np.ndarray, u_to: np.ndarray) -> AutoTrial:
    """One trial's registration for the callback (twin.engine_servo.AutoTrial): its model copy,
    the law's constants and its per-tick arrays (``arrays``, C-contiguous float64, kept alive by
    the caller)."""
    rig, gains = twin.params.rig_spec, twin.params.servo_gains
    t = AutoTrial()
    t.model = model._address
    t.n, t.settle, t.phase, t.period, t.fresh = n, settle, phase, period, int(fresh)
    t.delay, t.obs_kind, t.last_tick, t.nu = twin.params.gains.setpoint_delay_ticks, obs_kind, -1, twin.model.nu
    t.gravity_mode = 0 if rig.gravity == "off" else 1
    t.qpos_rotor[:] = [int(a) for a in twin.qpos_rotor]
    t.act_servo[:] = [int(a) for a in twin.act_servo]
    t.act_extra[:] = [int(a) for a in twin.act_extra]
    t.integral[:] = [int(b) for b in twin.servo_integral]
    t.t0, t.h, t.period_s, t.gain = t0, TICK, period * TICK, GAIN_PER_S
    t.step, t.g, t.vff = 2 * np.pi / MOTOR_ENCODER_CPR, rig.gravity_g, gains.velocity_feedforward
    t.kp[:], t.kd[:] = [float(v) for v in gains.kp], [float(v) for v in gains.kd]
    t.coupling[:] = COUPLING.ravel().tolist()
    t.coupling_inv[:] = COUPLING_INV.ravel().tolist()
    # the gravity feed-forward's joint-to-capstan map (Rig.gravity_to_capstan as a matrix)
    out = np.diag(GEARBOX / TRANSMISSION) if rig.gravity == "diagonal" else np.diag(GEARBOX) @ COUPLING_INV.T
    t.gravity_out[:] = out.ravel().tolist()
    t.lower[:], t.upper[:], t.error_limit[:] = LOWER.tolist(), UPPER.tolist(), ERROR_LIMIT.tolist()
    t.dh[:] = [float(v) for row in DH_ROWS for v in row[:4]]
    t.dh_joint[:] = [-1 if row[4] is None else row[4] for row in DH_ROWS]
    t.dh_kind[:] = [{"revolute": 0, "prismatic": 1, "fixed": 2}[row[5]] for row in DH_ROWS]
    t.mass[:] = list(CONTROLLER_LINK_MASS)
    t.com[:] = [v for c in CONTROLLER_LINK_COM for v in c]
    t.u_from[:], t.u_to[:] = [float(v) for v in u_from], [float(v) for v in u_to]
    for name, arr in arrays.items():
        assert arr.dtype == np.float64 and arr.flags.c_contiguous, name
        setattr(t, name, arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
    return t


def _run_group_c(twin: Twin, trials: Sequence[tuple[Commands, Injection | None]], start: Sequence[AutoState] | None,
                 tick0: int, period: int, chunk: int, snaps: list[int], n_ticks: int, threads: int | None,
                 progress: Callable[[int], None] | None) -> list[ContinuedRun]:
    """``_run_group`` of autonomous mode with the loop of periods in C: one step_batched call whose rollouts
    each span many correction periods, the callback making each tick's controls from the rollout's own
    state (twin.engine_servo's ``auto_trial``): the correction at each instant from the encoders, the
    interpolated set points saturated at the limits, the logged pose, the delayed set point and its
    velocity, the gravity feed-forward and the servo's input. The same law as the Python engine in
    another discretisation: the gravity feed-forward exact at every tick (the Python engine interpolates
    it between knots 5 ticks apart), the kinematics in C loops (not numpy's matrix products), the creep
    law once per rollout rather than once per period, the solver warm-started through the periods and
    the C-loop offset's rate continuous across them (as in the Python engine's calls, each continued from
    the offset of the tick before it, twin.replay._Plan.loop_previous); so it parts
    from the Python engine by encoder counts, as two runs from states a bit apart do
    (tests/test_autonomous.py bounds the difference). Quantised callback servos only (not the legacy
    rig's PID plugin); on the state-filtered build a fresh run is one call, the filter's history in the
    callback's activations (the Python engine cannot continue it past the first period).

    ``tick0``: the trials' first tick on their session's clock. The rollouts end at the session's
    multiples of ``chunk`` ticks (the creep law's updates), at the settle's end and at each
    snapshot, so a run continued from a snapshot is the same bits as the run that kept it."""
    if not c_engine_drives(twin):
        raise ValueError("autonomous engine 'c' needs every motor on the quantised callback servo (not the legacy "
                         "rig's PID plugin, nor sub-stepped physics): run it with engine='python'")
    delay = twin.params.gains.setpoint_delay_ticks
    m = len(trials)
    fresh = start is None
    settle = int(round(SETTLE_S / TICK)) if fresh else 0
    n_all = settle + n_ticks
    phase = tick0 % period
    bounds = tuple(sorted({0, settle, n_all, *(settle + k for k in snaps),
                           *(settle + k for k in range(-tick0 % chunk, n_ticks, chunk))}))
    paths = np.stack([c.jpos_d for c, _ in trials])  # (m, n, 7)
    # the call's commands: the paths saturated at the limits (the first is where a fresh run rests)
    first_cmds = [(_chunk_commands(np.clip(paths[i], LOWER, UPPER), f"{c.source}[0:{n_ticks}]"), inj)
                  for i, (c, inj) in enumerate(trials)]
    hist = None if fresh else [s.history for s in start]  # type: ignore[union-attr]
    nu = twin.model.nu
    time = (np.arange(n_all) - settle) * TICK
    bufs: list[dict[str, np.ndarray]] = []
    for i, (_c, inj) in enumerate(trials):
        path = np.ascontiguousarray(np.vstack([np.repeat(paths[i, :1], settle, axis=0), paths[i]]))
        obs = np.zeros((n_all, N_JOINTS))
        if inj is not None and inj.point in OBSERVATION_POINTS:
            obs = np.ascontiguousarray(inj.joint_offsets(np.where(time >= 0, time, -1.0)), float)
        pre = np.zeros((delay + 1, N_JOINTS))
        if not fresh:
            h = np.asarray(hist[i], float)  # type: ignore[index]
            pre = np.vstack([np.repeat(h[:1], max(0, delay + 1 - len(h)), axis=0), h])[-(delay + 1):]
        bufs.append({"path": path, "obs": obs, "pre": np.ascontiguousarray(pre),
                     "out_ctrl": np.zeros((n_all, nu)), "out_logged": np.zeros((n_all, N_JOINTS)),
                     "out_u": np.zeros((n_all, CORRECTED))})
    u0 = [(np.zeros(CORRECTED), np.zeros(CORRECTED)) if fresh else (np.asarray(s.u_from, float), np.asarray(s.u_to, float))
          for s in start or [None] * m]  # type: ignore[list-item]
    engine = BatchedEngine(twin, m, threads)
    copies = engine.copies()
    trial_of: dict[int, int] = {}  # id of a plan of the call: its trial
    structs: list[AutoTrial | None] = [None] * m
    keep: dict[int, list[AutoState | None]] = {k: [None] * m for k in snaps}
    breaks = tuple(settle + k for k in snaps)

    def state_of(i: int, physics: np.ndarray, creep: np.ndarray, tick: int) -> AutoState:
        """Trial i's state after ``tick`` call ticks: its physics and creep there, the logged poses its
        delayed set point still needs and the callback's correction of the period then running."""
        t = structs[i]
        return AutoState(physics.copy(), creep.copy(), bufs[i]["out_logged"][:tick][-(delay + 1):].copy(),
                         np.array(t.u_from[:]), np.array(t.u_to[:]))  # type: ignore[union-attr]

    def controls(k: int, plans: list, state0: np.ndarray) -> CallbackControls:
        idx = engine.groups[k]
        control = np.zeros((len(idx), n_all, nu))
        ctrl = np.zeros((len(idx), n_all, nu))
        group = []
        for j, (i, plan) in enumerate(zip(idx, plans)):
            trial_of[id(plan)] = i
            b = bufs[i]
            control[j][:, twin.act_motor] = plan.torque
            b["out_ctrl"] = ctrl[j]  # a view: the callback writes the group's buffer
            b["a_off"] = np.ascontiguousarray(injected(trials[i][1], time)[0], float)
            dm = joints_to_motors(plan.loop_offset)
            b["dm"] = np.ascontiguousarray(dm)
            first_rate = first_loop_rate(dm[0], plan.loop_motor_before())[None]  # a continued run's, else zero
            b["dm_vel"] = np.ascontiguousarray(np.concatenate([first_rate, np.diff(dm, axis=0) / TICK]))
            inj = trials[i][1]
            kind = 0 if inj is None or inj.point not in OBSERVATION_POINTS else (2 if inj.point in CONSISTENT_POINTS else 1)
            structs[i] = _auto_struct(twin, copies[i], b, n_all, settle, phase, period, fresh, kind, float(state0[j, 0]),
                                      *u0[i])
            group.append(structs[i])

        def on_break(tick: int, physics: np.ndarray, creep: np.ndarray) -> None:
            for j, i in enumerate(idx):
                keep[tick - settle][i] = state_of(i, physics[j], creep[j], tick)

        return CallbackControls(control, ctrl, group, bounds, breaks, on_break)

    done = [0]

    def counted(ticks: int) -> None:  # the call's ticks, the settle's not counted (as the Python engine)
        before = done[0]
        done[0] += ticks
        if progress is not None and done[0] > settle:
            progress(done[0] - max(before, settle))

    def record(seg: Segment) -> tuple[Segment, list[RawRun]]:  # on the group's own thread, as it finishes
        plans = [dataclasses.replace(p, jpos_d=bufs[trial_of[id(p)]]["out_logged"]) for p in seg.plans]
        return seg, record_segments(twin, [dataclasses.replace(seg, plans=plans)])

    done_groups = step_batched(twin, first_cmds, threads=threads, settle_s=SETTLE_S if fresh else 0.0,
                               start=None if fresh else [(s.physics, s.creep) for s in start],  # type: ignore[union-attr]
                               history=hist, engine=engine, progress=counted, finish=record, callback=controls)
    out = []
    for g, (seg, raws) in zip(engine.groups, done_groups):
        for j, (i, raw) in enumerate(zip(g, raws)):
            out.append(ContinuedRun(raw, state_of(i, seg.state[j], seg.creep[j], n_all), {k: v[i] for k, v in keep.items()},  # type: ignore[misc]
                                    bufs[i]["out_u"][settle:].copy()))
    return out


def run_trial(commands: Commands, injection: Injection | None, load: str, params: TwinParams | None = None,
              torque_logging: str = "execution", rate_hz: float | None = None, threads: int | None = None,
              progress: Callable[[int], None] | None = None) -> TrialResult:
    """One autonomous trial: the clean and the attacked controlled runs of the path ``commands``
    (batched together), their 1 kHz telemetry and the realised deviation (twin.trial's
    measure_deviation: reported joint, Jacobian tip mm, physical tip mm). ``rate_hz``: the log's
    row rate, which sets the correction period (default: the twin's)."""
    from twin.params import TwinParams
    from twin.trial import TrialResult, measure_deviation, telemetry_from_run

    params = params or TwinParams.default()
    twin = Twin(load, params, servo_in_engine=True)
    rate = twin_log_rate(params.log_rate_hz, rate_hz)
    jobs = [(commands, None)] + ([] if injection is None else [(commands, injection)])
    runs = [r.raw for r in run_continued(twin, "autonomous", jobs, rate, threads=threads, progress=progress)]
    clean = telemetry_from_run(runs[0], None, torque_logging)
    if injection is None:
        return TrialResult(clean, clean, None, None, runs[0], runs[0])
    attacked = telemetry_from_run(runs[1], injection, torque_logging)
    return TrialResult(clean, attacked, injection, measure_deviation(clean, attacked, injection, runs[0], runs[1]),
                       runs[0], runs[1])


def positioning_tip(q: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Tip (n, 3) m of joints ``q`` (n, 7) with the tool joints at the path's set points: what
    the controller regulates."""
    q = np.array(q, float)
    q[:, CORRECTED:] = path[:, CORRECTED:]
    return tip_position(q)


def step_response(load: str = "500g", magnitude_deg: float = 1.0, duration: float = 6.0, offset: float = 20.0,
                  onset: float = 2.0) -> dict[str, float]:
    """The autonomous loop on the uiuc-teleop path from ``offset`` s: clean tracking (the reported
    and the true positioning tip against the path, RMS and peak mm after the first second, in
    autonomous mode and in teleoperation on the same path), and a C step of ``magnitude_deg`` on
    J1 at ``onset`` s: the final true J1 deviation from the clean run (deg; the controller drives
    it to -magnitude), the settling time (s from onset until the deviation last leaves the 10 %
    band around its final value) and the peak physical tip displacement in both modes (mm)."""
    from twin.commands import uiuc_teleop
    from twin.params import TwinParams
    from twin.trial import telemetry_from_run

    params = TwinParams.default()
    twin = Twin(load, params, servo_in_engine=True)
    path = uiuc_teleop(duration, offset)
    inj = Injection("C", "step", 0, nominal_magnitude("C", 0, magnitude_deg, params.gains), onset)
    out: dict[str, float] = {"load": load, "offset_s": offset, "duration_s": duration,  # type: ignore[dict-item]
                             "gain_per_s": GAIN_PER_S, "correction_period_s": correction_ticks(params.log_rate_hz) * TICK}
    for mode in MODES:
        clean, att = run_continued(twin, mode, [(path, None), (path, inj)], params.log_rate_hz)
        t = clean.raw.time
        after = t >= 1.0
        target = tip_position(path.jpos_d)
        rep = np.linalg.norm(positioning_tip(telemetry_from_run(clean.raw).jpos, path.jpos_d) - target, axis=1) * MM_PER_M
        true = np.linalg.norm(positioning_tip(clean.raw.q_link, path.jpos_d) - target, axis=1) * MM_PER_M
        out[f"{mode}_reported_rms_mm"] = float(np.sqrt(np.mean(rep[after] ** 2)))
        out[f"{mode}_reported_peak_mm"] = float(rep[after].max())
        out[f"{mode}_true_rms_mm"] = float(np.sqrt(np.mean(true[after] ** 2)))
        out[f"{mode}_true_peak_mm"] = float(true[after].max())
        phys = np.linalg.norm(tip_position(att.raw.q_link) - tip_position(clean.raw.q_link), axis=1) * MM_PER_M
        out[f"{mode}_c_step_physical_peak_mm"] = float(phys.max())
        if mode == "autonomous":
            dev = np.degrees(att.raw.q_link[:, 0] - clean.raw.q_link[:, 0])
            on = t >= onset
            final = float(np.mean(dev[t >= t[-1] - 0.5]))
            outside = np.flatnonzero(on & (np.abs(dev - final) > 0.1 * abs(final)))
            out["c_step_final_deviation_deg"] = final
            out["c_step_settling_s"] = float(t[outside[-1]] - onset) if len(outside) else 0.0
    return out

