"""Trials: clean and attacked replays from the same commands, their telemetry and deviation.

The realised deviation is measured from the simulation (DESIGN.md): the reported-joint
deviation the injection caused (rad, also given in deg), the tip displacement that
deviation means at the pose from the Jacobian (mm), and the true tip displacement (mm).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from twin.commands import Commands
from twin.injection import CONTROLLER_LOGGED_POINTS, Injection, check_feasible
from twin.kinematics import MM_PER_M, tip_mm_per_unit, tip_position
from twin.model import Twin
from twin.params import TwinParams
from twin.replay import RawRun, run_batched, run_reference
from twin.rig import DAC_SIGN, LEGACY, Rig, get_rig
from twin.sensor import read, sensor_for
from twin.telemetry import Telemetry
from twin.transmission import NM_PER_COUNT, joints_to_motors, quantise_external, quantise_motor

ENGINES = ("reference", "batched")


def logged_torque(injection: Injection | None, torque_logging: str) -> str:
    """The torque logging a run's log carries under ``injection``: ``torque_logging``, except
    ``controller`` under a point that writes the controller's own torque and DAC to the log
    (twin.injection.CONTROLLER_LOGGED_POINTS: B-consistent)."""
    return "controller" if injection is not None and injection.point in CONTROLLER_LOGGED_POINTS else torque_logging


@dataclass(frozen=True)
class _SoftwareAngles:
    """What the sensor reads a run through: its rig, whether the run logs as the legacy rig (or
    was made before the rigs), the software's motor angles per tick (rad) and the rotor angles at
    the tick before the first (None where the first velocity is zero: legacy, or no predecessor)."""

    rig: Rig
    legacy: bool
    software: np.ndarray
    before: np.ndarray | None

    @classmethod
    def of(cls, raw: RawRun) -> _SoftwareAngles:
        rig = get_rig(raw.rig or LEGACY.name)
        legacy = rig.log_tau == "written" or raw.tau_law is None
        software = quantise_motor(raw.q_rotor) if legacy or raw.mpos_sw is None else raw.mpos_sw
        return cls(rig, legacy, software, None if legacy else raw.q_rotor_before)


def telemetry_from_run(raw: RawRun, injection: Injection | None = None, torque_logging: str = "execution") -> Telemetry:
    """1 kHz telemetry of a run as the RAVEN software would publish it.

    Reported joints come from the software's motor angles (4000-cpr encoders, low-passed on a
    filtered rig) through the rigid coupling (cable stretch is invisible in them); mvel is their
    1 ms difference, the first against the tick before the run (``RawRun.q_rotor_before``), as the
    controller differenced it. The run's sensor (twin.sensor: ``exact``, or the UIUC build's fitted float32
    sensor; the rig's default unless the parameters name one) computes these columns. An
    observation-path injection (C, C-loop, C-consistent) is written by ``Injection.edit_log``.
    On the source's builds (twin.rig) tau is the float law before truncation and clip and
    dac_val the commanded counts in the software's sign (``twin.rig.DAC_SIGN``);
    ``torque_logging`` ``execution`` adds a torque injection to both (the log carries it),
    ``controller`` logs the software's own values, as a ``B-consistent`` injection
    (twin.injection.CONTROLLER_LOGGED_POINTS) always does. On the legacy rig (and runs made before the
    rigs) tau is the torque as written (``execution``) or the controller's written torque
    (``controller``), dac the written counts in the twin's sign.
    """
    if torque_logging not in ("execution", "controller"):
        raise ValueError(f"torque_logging {torque_logging!r}: expected 'execution' or 'controller'")
    torque_logging = logged_torque(injection, torque_logging)
    sw = _SoftwareAngles.of(raw)
    rig, legacy = sw.rig, sw.legacy
    sensed = read(sensor_for(rig.name, raw.sensor), rig, raw.q_rotor, sw.software, sw.before)
    jpos = sensed.jpos
    tip = tip_position(jpos)  # the software's pos field, computed before a C injection edits jpos
    if legacy:
        tau = raw.tau_written.copy() if torque_logging == "execution" else raw.tau_ctrl.copy()
        dac = raw.dac.copy()
    else:
        injected = raw.tau_written - raw.tau_ctrl  # a torque injection as written (zero without one)
        tau = raw.tau_law + injected if torque_logging == "execution" else raw.tau_law.copy()
        counts = raw.dac_cmd + np.round(injected / NM_PER_COUNT).astype(np.int64) if torque_logging == "execution" \
            else raw.dac_cmd
        dac = DAC_SIGN * counts
    tel = Telemetry(
        time=raw.time.copy(),
        jpos=jpos,
        jpos_d=raw.jpos_d.copy(),
        mpos=sensed.mpos,
        mpos_d=joints_to_motors(raw.jpos_d),
        mvel=sensed.mvel,
        jvel=sensed.jvel,
        tau=tau,
        dac=dac,
        enc=quantise_external(raw.q_link[:, :3]),
        tip=tip,
    )
    return tel if injection is None else injection.edit_log(tel)


def sampled_velocities(raw: RawRun, ticks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """mvel and jvel (k, 7) of ``telemetry_from_run(raw)`` at the run's ``ticks`` (k,) alone, bit for
    bit: each from the reading of its tick and of the tick before (``RawRun.q_rotor_before`` before
    the first), so a log of a few rows per second need not read every tick. NaN on a filtered rig,
    whose velocity needs every tick's filter state."""
    ticks = np.asarray(ticks, np.int64)
    sw = _SoftwareAngles.of(raw)
    rig, software, before = sw.rig, sw.software, sw.before
    if rig.state_filter:
        nan = np.full((len(ticks), 7), np.nan)
        return nan, nan.copy()
    prev = np.maximum(ticks - 1, 0)
    q_prev, m_prev = raw.q_rotor[prev].copy(), software[prev].copy()
    first = ticks == 0  # no tick before in the run: the one before it, or the tick itself (zero velocity)
    q_prev[first] = raw.q_rotor[0] if before is None else before
    m_prev[first] = software[0] if before is None else quantise_motor(before)
    q, m = np.empty((2 * len(ticks), 7)), np.empty((2 * len(ticks), 7))
    q[0::2], q[1::2], m[0::2], m[1::2] = q_prev, raw.q_rotor[ticks], m_prev, software[ticks]
    r = read(sensor_for(rig.name, raw.sensor), rig, q, m)
    return r.mvel[1::2], r.jvel[1::2]


@dataclass(frozen=True)
class Deviation:
    """What an injection did, measured over the corrupted span (from onset to the end).

    ``reported`` is the peak |deviation| of the reported joint (RMS for noise), in joint
    units (rad or m); ``reported_deg`` the same in degrees (rotary joints; NaN on insertion);
    ``tip_mm`` that deviation at the tip from the Jacobian at the onset pose; ``physical_tip_mm``
    the peak (RMS for noise) true tip displacement between the attacked and clean runs.
    """

    reported: float
    reported_deg: float
    tip_mm: float
    physical_tip_mm: float


def measure_deviation(
    clean: Telemetry, attacked: Telemetry, injection: Injection, clean_run: RawRun, attacked_run: RawRun
) -> Deviation:
    """Measure the realised deviation of ``injection`` from a clean/attacked pair."""
    span = clean.time >= injection.onset
    if not span.any():
        raise ValueError(f"injection onset {injection.onset} s is after the end of the trial ({clean.time[-1]:.3f} s)")
    j = injection.joint
    dq = (attacked.jpos[span, j] - clean.jpos[span, j])
    true_tip = tip_position(attacked_run.q_link[span]) - tip_position(clean_run.q_link[span])
    dtip = np.linalg.norm(true_tip, axis=1) * MM_PER_M
    reduce = (lambda x: float(np.sqrt(np.mean(x**2)))) if injection.pattern == "noise" else (lambda x: float(np.max(np.abs(x))))
    reported = reduce(dq)
    pose = clean.jpos[np.argmax(span)]
    return Deviation(
        reported=reported,
        reported_deg=float(np.degrees(reported)) if j != 2 else float("nan"),
        tip_mm=float(tip_mm_per_unit(pose)[j] * reported),
        physical_tip_mm=reduce(dtip),
    )


@dataclass(frozen=True)
class TrialResult:
    """Clean and attacked telemetry (1 kHz) of one trial, and the realised deviation."""

    clean: Telemetry
    attacked: Telemetry
    injection: Injection | None
    deviation: Deviation | None
    clean_run: RawRun
    attacked_run: RawRun


def run_trials(
    commands: list[Commands] | Commands,
    injections: list[Injection | None],
    load: str = "unloaded",
    params: TwinParams | None = None,
    engine: str = "batched",
    threads: int | None = None,
    torque_logging: str = "execution",
    progress: Callable[[int], None] | None = None,
    feasible_only: bool = True,
) -> list[TrialResult]:
    """Run one trial per injection (with a clean twin of each) on the same commands.

    ``commands`` is one set shared by all trials or one per trial (of any lengths: the batched
    engine runs each length as one batch). A clean run is simulated once per distinct command
    set. The simulation is deterministic: the same inputs give the same numbers. ``progress``
    (batched engine) gets the ticks finished per chunk. ``feasible_only`` (default): refuse,
    before any physics, an injection the robot cannot execute on its commands
    (twin.injection.check_feasible raises InfeasibleInjection: the check ``raven2-twin simulate``
    makes); False runs it anyway, e.g. to study what the e-stop or a limit does.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine {engine!r}: expected one of {', '.join(ENGINES)}")
    params = params or TwinParams.default()
    cmds = [commands] * len(injections) if isinstance(commands, Commands) else list(commands)
    if len(cmds) != len(injections):
        raise ValueError(f"{len(cmds)} command sets for {len(injections)} injections")
    if feasible_only:
        for c, inj in zip(cmds, injections):
            if inj is not None:
                check_feasible(inj, c, params.gains)
    distinct: list[Commands] = []
    for c in cmds:
        if not any(c is d for d in distinct):
            distinct.append(c)
    # a C injection edits only the log: its physics is the clean run's, so it is not simulated again
    simulated = [(c, inj) for c, inj in zip(cmds, injections) if inj is not None and not inj.log_only]
    jobs = [(c, None) for c in distinct] + simulated
    if engine == "batched":
        twin = Twin(load, params, servo_in_engine=True)
        runs: list[RawRun] = [None] * len(jobs)  # type: ignore[list-item]
        for n in sorted({c.n for c, _ in jobs}):  # rollout batches trials of one length
            group = [i for i, (c, _) in enumerate(jobs) if c.n == n]
            for i, run in zip(group, run_batched(twin, [jobs[i] for i in group], threads, progress=progress)):
                runs[i] = run
    else:
        twin = Twin(load, params)
        runs = [run_reference(twin, c, inj) for c, inj in jobs]
    clean_runs = {id(c): r for c, r in zip(distinct, runs)}
    attacked = iter(runs[len(distinct):])
    out = []
    for c, inj in zip(cmds, injections):
        clean_run = clean_runs[id(c)]
        clean = telemetry_from_run(clean_run, None, torque_logging)
        if inj is None:
            out.append(TrialResult(clean, clean, None, None, clean_run, clean_run))
            continue
        run = clean_run if inj.log_only else next(attacked)
        tel = telemetry_from_run(run, inj, torque_logging)
        out.append(TrialResult(clean, tel, inj, measure_deviation(clean, tel, inj, clean_run, run), clean_run, run))
    return out


def run_trial(
    commands: Commands,
    injection: Injection | None = None,
    load: str = "unloaded",
    params: TwinParams | None = None,
    engine: str = "batched",
    torque_logging: str = "execution",
    progress: Callable[[int], None] | None = None,
    feasible_only: bool = True,
) -> TrialResult:
    """One trial: clean and attacked runs of ``commands`` (see ``run_trials``)."""
    return run_trials(commands, [injection], load, params, engine, torque_logging=torque_logging, progress=progress,
                      feasible_only=feasible_only)[0]
