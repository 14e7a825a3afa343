"""Do the two replay engines log the same motor torque? Where do they differ, and by how much?

Issue 9 item 6. Runs the same clean commands through ``twin.replay.run_reference`` (the RAVEN
control path tick by tick) and ``twin.replay.run_batched`` (mujoco.rollout, in-engine servo)
and reports per positioning joint J1-J3:

- ``tau_rel_rms``: RMS of (batched - reference) logged torque (1 kHz, execution logging) over
  the reference's torque RMS;
- ``r2``: the torque-to-motion R^2 (calibration.identify.torque_motion) of each engine's log,
  resampled with ``resample_hold`` to the parameters' own log rate (``TwinParams.log_rate_hz``,
  or ``--log-rate``) and decimated to detector frames (``twin.timebase.DECIMATION``), as
  calibration reads it (``r2_pooled``: fitted over all five frame phases of the log at once);
- ``ingredients``: the reference law recomputed on the reference's own states with one
  ingredient at a time replaced by what the batched engine's in-engine servo does (exact
  velocity, unquantised position, gravity at the delayed desired pose every 5 ticks, no DAC
  rounding, no soft clip, the undelayed set point), each as RMS change over the reference's
  torque RMS; ``engine_law_on_reference_states`` all of them together, and
  the tick-level difference that remains is the engines' different states;
- ``batched_smooth_servo``: the same for the batched engine with ``Twin(quantised_servo=False)``
  (an exact-velocity PD without quantisation: the engine before issue 9 item 6);
- ``floor``: the same comparisons between the reference and the reference run on commands
  shifted by ``PERTURBATION`` rad on J1-J3 (physically nothing): the quantised loop is so
  sensitive that this alone sets the floor any tick-level torque comparison can reach;
- ``tau_smooth_rel_rms``: as ``tau_rel_rms`` on the torques' ``SMOOTH_TICKS`` moving means;
- ``noise_ratio``: RMS of the torque's tick-level part (torque minus its ``NOISE_TICKS``
  moving mean: the velocity-quantisation noise) over the reference's, per engine.

Not registered in the CLI. Run: ``python -m experiments.benchmarks.engine_agreement --duration 20 --json FILE``
(8 cases, about 5 min on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from calibration.identify import torque_motion
from twin.commands import Commands, sweep, teleop
from twin.control import control_torque, software_dac
from twin.kinematics import gravity_torque
from twin.model import Twin
from twin.params import TICK, TwinParams
from twin.replay import SETTLE_S, _plan, gravity_feedforward, run_batched, run_reference
from twin.telemetry import Telemetry, resample_hold
from twin.timebase import DECIMATION, twin_log_rate
from twin.transmission import (
    NM_PER_COUNT,
    POSITIONING,
    joints_to_motors,
    motors_to_joints,
    quantise_motor,
)
from twin.trial import telemetry_from_run

PERTURBATION = 1e-9  #: rad (m on J3) added to the commands for the reference's self-floor
SMOOTH_TICKS = 100  #: 1 kHz ticks of the moving mean of the smoothed-torque comparison
NOISE_TICKS = 5  #: 1 kHz ticks of the moving mean whose residual is the torque's tick-level noise


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.asarray(x) ** 2, axis=0))


def torque_motion_r2(tel: Telemetry, rate_hz: float, pooled: bool = False) -> list[float]:
    """Torque-to-motion R^2 per positioning joint of ``tel`` logged at ``rate_hz`` rows/s (hold
    resampling) and decimated to detector frames (twin.timebase.DECIMATION), as calibration reads
    it. ``pooled``: one fit over all DECIMATION frame phases of the log as separate segments (the
    same relation on DECIMATION times the frames: a short run's R^2 with less sampling noise)."""
    log = resample_hold(tel, rate_hz)
    phases = [log.take(slice(i, None, DECIMATION)) for i in range(DECIMATION if pooled else 1)]
    return [torque_motion([(d.jpos[:, j], d.tau[:, j]) for d in phases]).r2 for j in POSITIONING]


def smooth(tau: np.ndarray, ticks: int = SMOOTH_TICKS) -> np.ndarray:
    """Moving mean over ``ticks`` 1 kHz ticks of (n, k) torques (same length, zero padded ends)."""
    kernel = np.ones(ticks) / ticks
    return np.column_stack([np.convolve(tau[:, j], kernel, mode="same") for j in range(tau.shape[1])])


def agreement(reference: Telemetry, other: Telemetry, log_rate_hz: float) -> dict[str, list[float]]:
    """Torque agreement of ``other`` with ``reference`` on J1-J3: tick-level and smoothed RMS
    difference over the reference's torque RMS, the noise ratio, and both R^2."""
    r, o = reference.tau[:, :3], other.tau[:, :3]
    scale = _rms(r)
    inner = slice(SMOOTH_TICKS, -SMOOTH_TICKS)
    return {
        "tau_rel_rms": (_rms(o - r) / scale).tolist(),
        "tau_smooth_rel_rms": (_rms((smooth(o) - smooth(r))[inner]) / scale).tolist(),
        "noise_ratio": (_rms((o - smooth(o, NOISE_TICKS))[inner]) / _rms((r - smooth(r, NOISE_TICKS))[inner])).tolist(),
        "r2": torque_motion_r2(other, log_rate_hz),
        "r2_reference": torque_motion_r2(reference, log_rate_hz),
        "r2_pooled": torque_motion_r2(other, log_rate_hz, pooled=True),
        "r2_pooled_reference": torque_motion_r2(reference, log_rate_hz, pooled=True),
    }


def ingredients(twin: Twin, commands: Commands, ref_q_rotor: np.ndarray, ref_tau: np.ndarray) -> dict[str, list[float]]:
    """Each of the batched engine's departures from the reference law, applied alone to the
    reference's own states: RMS change of the written torque over the reference's torque RMS
    (J1-J3; the first tick, whose velocity needs the settle, is left out). The law is the twin's
    rig's (twin.rig: its gravity, DAC rule and clip, and its latency: the torque written at tick k
    is the command of tick k - 1)."""
    gains = twin.params.servo_gains
    rig = twin.params.rig_spec
    plan = _plan(commands, None, SETTLE_S, gains.setpoint_delay_ticks)
    keep = slice(plan.settle, None)
    setpoint = plan.setpoint[keep]
    m_true = ref_q_rotor
    m_q = quantise_motor(m_true)
    jpos_rep = motors_to_joints(m_q)
    grav_rep = rig.gravity_to_capstan(gravity_torque(jpos_rep, g=rig.gravity_g))
    grav_ff = gravity_feedforward(plan.setpoint, rig=rig)[keep]
    clip_nm = rig.clip * NM_PER_COUNT

    def law(m_p: np.ndarray, m_v: np.ndarray, grav: np.ndarray, sp: np.ndarray = setpoint,
            dac: bool = True, clip: bool = True) -> np.ndarray:
        m_d = joints_to_motors(sp)
        # the P term reads m_p and the D term differentiates m_v (the same array in the real law)
        tau = control_torque(gains, m_p, m_d, grav) + np.asarray(gains.kd) * (
            np.diff(np.vstack([m_p[:1], m_p]), axis=0) - np.diff(np.vstack([m_v[:1], m_v]), axis=0)) / TICK
        if not clip:
            written = rig.dac_counts(tau) * NM_PER_COUNT if dac else tau
        elif not dac:
            written = np.clip(tau, -clip_nm, clip_nm)
        else:
            written = software_dac(rig, tau) * NM_PER_COUNT
        return np.vstack([np.zeros((1, written.shape[1])), written[:-1]]) if rig.latency_ticks else written

    full = law(m_q, m_q, grav_rep)
    scale = _rms(ref_tau[1:, :3])
    variants = {
        "reproduced": full,
        "velocity_exact": law(m_q, m_true, grav_rep),
        "position_unquantised": law(m_true, m_q, grav_rep),
        "gravity_at_desired_every_5": law(m_q, m_q, grav_ff),
        "no_dac_rounding": law(m_q, m_q, grav_rep, dac=False),
        "no_soft_clip": law(m_q, m_q, grav_rep, clip=False),
        "setpoint_undelayed": law(m_q, m_q, grav_rep, sp=commands.jpos_d),
        "engine_law_on_reference_states": law(m_true, m_true, grav_ff, dac=False),
    }
    out = {k: (_rms((v - ref_tau)[1:, :3]) / scale).tolist() for k, v in variants.items()}
    out["clipped_fraction"] = np.mean(np.abs(full[:, :3]) >= clip_nm[:3] - 1e-12, axis=0).tolist()
    return out


def compare(commands: Commands, load: str, params: TwinParams, log_rate_hz: float) -> dict:
    """Both engines on ``commands``: torque agreement and R^2, the reference's self-floor, and
    the ingredients of the difference."""
    t0 = time.perf_counter()
    ref_twin = Twin(load, params)
    ref = run_reference(ref_twin, commands)
    t_ref = time.perf_counter() - t0
    shifted = commands.jpos_d.copy()
    shifted[:, :3] += PERTURBATION
    ref2 = run_reference(Twin(load, params), Commands(shifted, "perturbed"))
    t0 = time.perf_counter()
    bat = run_batched(Twin(load, params, servo_in_engine=True), [(commands, None)], threads=1)[0]
    t_bat = time.perf_counter() - t0
    smooth_servo = run_batched(Twin(load, params, servo_in_engine=True, quantised_servo=False), [(commands, None)],
                               threads=1)[0]
    tr = telemetry_from_run(ref)
    return {
        "log_rate_hz": log_rate_hz,
        "tau_rms_reference_nm": _rms(tr.tau[:, :3]).tolist(),
        "batched": agreement(tr, telemetry_from_run(bat), log_rate_hz),
        "batched_smooth_servo": agreement(tr, telemetry_from_run(smooth_servo), log_rate_hz),
        "floor": agreement(tr, telemetry_from_run(ref2), log_rate_hz),
        "ingredients": ingredients(ref_twin, commands, ref.q_rotor, ref.tau_written),
        "wall_s": {"reference": t_ref, "batched_one_thread": t_bat},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, help="s of commands per case (default 20)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--commands", default="sweep,teleop")
    p.add_argument("--loads", default="unloaded,500g")
    p.add_argument("--params", default="default,facts", help="default (shipped calibration) and/or facts")
    p.add_argument("--log-rate", type=float, help="rows/s of the logs the R^2 is read from (default: the "
                   "parameters' own TwinParams.log_rate_hz)")
    p.add_argument("--json", type=Path, help="write the results here")
    a = p.parse_args(argv)
    gens = {"sweep": sweep, "teleop": teleop}
    sets = {"default": TwinParams.default, "facts": TwinParams}
    results = []
    for pname in a.params.split(","):
        params = sets[pname]()
        rate = twin_log_rate(params.log_rate_hz, a.log_rate, "--log-rate")
        for cname in a.commands.split(","):
            commands = gens[cname](a.duration, seed=a.seed)
            for load in a.loads.split(","):
                r = {"params": pname, "commands": cname, "load": load, "duration_s": a.duration, "seed": a.seed,
                     **compare(commands, load, params, rate)}
                results.append(r)
                fmt = lambda xs: " / ".join(f"{x:.3f}" for x in xs)  # noqa: E731
                print(f"{pname} {cname} {load} ({rate:g} rows/s), J1 / J2 / J3; R2 reference {fmt(r['batched']['r2_reference'])}")
                for who in ("batched", "batched_smooth_servo", "floor"):
                    w = r[who]
                    print(f"  {who:8s} tau {fmt(w['tau_rel_rms'])}  smoothed {fmt(w['tau_smooth_rel_rms'])}  "
                          f"noise ratio {fmt(w['noise_ratio'])}  R2 {fmt(w['r2'])}  pooled {fmt(w['r2_pooled'])} "
                          f"(reference {fmt(w['r2_pooled_reference'])})")
                for k, v in r["ingredients"].items():
                    print(f"    {k:32s} {fmt(v)}")
    if a.json:
        a.json.write_text(json.dumps({"cases": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
