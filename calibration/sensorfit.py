"""Fit and check the UIUC build's sensor model (twin.sensor) on the vendored 1 kHz recordings.

``python -m experiments.cli.sensorfit --json results/sensor_fit.json``. Every value is fitted on the
first half of each recording (rows 1-5000 of ``test_joint123.csv`` and ``dac_mvel_mpos.txt``) and
checked on the second (rows 5001-10000). The twin's side of each statistic runs the recorded motion
through the ``uiuc-2015`` rig's sensing path: the recorded motor angle as the true rotor angle,
the 4000-cpr encoder, the rig's low-pass, then the sensor (``exact`` or the fitted one), so a
difference is the sensor's and not the plant's (docs/sensors.md).

What it measures, per positioning motor / joint (shoulder, elbow, insertion):
- ``coupling_sd`` / ``coupling_maxdev``: jpos minus the twin's inverse coupling of mpos, in counts of
  the joint's own motor (detectors.consistency's coupling residual), SD and largest |deviation|
  after removing the median;
- ``coupling_sd_linear``: the same after removing its least-squares fit on the three mpos (what the
  software's own constants do not leave: the float32 rounding);
- ``step_frac_mean`` / ``step_min``: mean distance of the 1 ms mpos steps from whole counts, and the
  smallest non-zero |step| (counts);
- ``comb_r``: coherence of the filter's numerator comb: with y the filtered angle, A(z) y / B0 is
  the sum x + 3 x1 + 3 x2 + x3 of raw encoder angles, a whole number of counts plus a constant
  when the encoder is 4000-cpr, the filter the source's and the arithmetic exact (1: perfectly
  on a comb); float32 rounding lowers it;
- ``mvel_vs_diff_sd``: mvel minus the 1 ms difference of the logged mpos, deg/s;
- ``jvel_vs_coupled_sd``: jvel minus the inverse coupling of mvel, deg/s.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter

from twin.realdata import read_dac, read_joint123
from twin.rig import LPF_A, LPF_B, UIUC_2015, lowpass
from twin.sensor import EXACT, UIUC_2015_SENSOR, Sensor, read
from twin.timebase import TICK
from twin.transmission import JOINT_PER_COUNT, MOTOR_ENCODER_CPR, TRANSMISSION, motors_to_joints, quantise_motor

DEG = np.pi / 180
COUNT = 2 * np.pi / MOTOR_ENCODER_CPR
HALF = 5000  #: rows of each recording's fit part; the rest is the check part
STATS = ("coupling_sd", "coupling_maxdev", "coupling_sd_linear", "step_frac_mean", "step_min", "comb_r",
         "mvel_vs_diff_sd", "jvel_vs_coupled_sd")


def comb(y: np.ndarray, b: tuple[float, ...] = LPF_B, a: tuple[float, ...] = LPF_A,
         cpr: int = MOTOR_ENCODER_CPR) -> tuple[float, float]:
    """Coherence (0-1) and phase (cycles) of the filter's numerator comb in a filtered angle
    ``y`` (n,) rad: A(z) y / (B0 step) less the non-integer part of B / B0 times the counts."""
    s = 2 * np.pi / cpr
    ay = y[3:] - a[0] * y[2:-1] - a[1] * y[1:-2] - a[2] * y[:-3]
    c = np.asarray(b) / b[0]
    u = ay / b[0] / s - sum((c[i] - round(c[i])) * y[3 - i : len(y) - i] / s for i in range(4))
    m = np.exp(2j * np.pi * u).mean()
    return float(abs(m)), float(np.angle(m) / (2 * np.pi) % 1.0)


def statistics(mpos: np.ndarray, jpos: np.ndarray, mvel: np.ndarray, jvel: np.ndarray) -> dict[str, list[float]]:
    """The module's statistics of one part: positioning columns (n, 3) in rad, rad/s (m, m/s)."""
    full = np.zeros((len(mpos), 7))
    full[:, :3] = mpos
    r = (jpos - motors_to_joints(full)[:, :3]) / JOINT_PER_COUNT[:3]
    dev = r - np.median(r, axis=0)
    x = np.column_stack([np.ones(len(mpos)), mpos])
    lin = r - x @ np.linalg.lstsq(x, r, rcond=None)[0]
    steps = np.diff(mpos, axis=0) / COUNT
    frac = np.abs(steps - np.round(steps))
    nonzero = np.abs(steps) > 0
    fv = np.zeros((len(mvel), 7))
    fv[:, :3] = mvel
    out = {
        "coupling_sd": dev.std(axis=0),
        "coupling_maxdev": np.abs(dev).max(axis=0),
        "coupling_sd_linear": lin.std(axis=0),
        "step_frac_mean": frac.mean(axis=0),
        "step_min": [float(np.abs(steps[nonzero[:, k], k]).min()) for k in range(3)],
        "comb_r": [comb(mpos[:, k])[0] for k in range(3)],
        "mvel_vs_diff_sd": (mvel[1:] - np.diff(mpos, axis=0) / TICK).std(axis=0) / DEG,
        "jvel_vs_coupled_sd": (jvel - motors_to_joints(fv)[:, :3]).std(axis=0) / DEG,
    }
    return {k: [float(v) for v in vals] for k, vals in out.items()}


def twin_columns(mpos_real: np.ndarray, sensor: Sensor) -> tuple[np.ndarray, ...]:
    """The uiuc-2015 rig's sensed columns (n, 3 each) of the recorded motion ``mpos_real`` (n, 3) rad
    taken as the true rotor angle, read through ``sensor``."""
    q = np.zeros((len(mpos_real), 7))
    q[:, :3] = mpos_real
    sw = lowpass(quantise_motor(q))
    s = read(sensor, UIUC_2015, q, sw)
    return s.mpos[:, :3], s.jpos[:, :3], s.mvel[:, :3], s.jvel[:, :3]


def fit_coupling(mpos: np.ndarray, jpos: np.ndarray) -> dict[str, float]:
    """The software's forward-coupling constants (fwd_cable_coupling.cpp's form) from jpos on mpos
    (n, 3 each, rad / m), least squares through the origin, lower-triangular."""
    c = [np.linalg.lstsq(mpos[:, : k + 1], jpos[:, k], rcond=None)[0] for k in range(3)]
    tr1, tr2, tr4 = 1 / c[0][0], 1 / c[1][1], 1 / c[2][2]
    c01 = -c[1][0] * tr1
    c12 = -c[2][1] * tr2
    c02 = c12 * c01 - c[2][0] * tr1
    return {"tr1": tr1, "tr2": tr2, "tr4": tr4, "c01": c01, "c02": c02, "c12": c12}


def run() -> dict:
    """Fit on the first halves, check on the second; the JSON's content."""
    joint, dac = read_joint123(), read_dac()
    fit, check = slice(0, HALF), slice(HALF, None)
    coupling = fit_coupling(joint.mpos[fit], joint.jpos[fit])
    # the encoder and the filter from the shoulder's comb (the elbow's and insertion's are hidden by
    # float32 rounding at their larger angles)
    m0 = dac.mpos[fit, 0]
    cpr_scan = {str(c): comb(m0, cpr=c)[0] for c in (3999, 4000, 4001, 4096, 8000)}
    corner_scan = {}
    for fc in range(100, 141):
        b, a = butter(3, fc / 500.0)
        corner_scan[str(fc)] = comb(m0, tuple(b), tuple(-a[1:]))[0]
    # the offset: the recorded comb's phase against the twin's float32 filter on the same motion at offset 0
    twin_m0 = twin_columns(dac.mpos[fit], UIUC_2015_SENSOR)[0][:, 0]
    phase_real, phase_twin = comb(m0)[1], comb(twin_m0)[1]
    gain = float(np.sum(LPF_B) / LPF_B[0])
    offset = ((phase_real - phase_twin + 0.5) % 1.0 - 0.5) / gain
    # the logged tau against the DAC one row later in dac_mvel_mpos.txt (the joint file has one row more)
    from twin.transmission import NM_PER_COUNT
    x = -joint.tau[1:, :3] / NM_PER_COUNT[:3]
    trunc_agree = [float(np.mean(np.trunc(x[:, k]) == dac.dac[:-1, k])) for k in range(3)]
    shifts = {}
    for s in (-1, 0, 1):
        a = joint.jpos[max(0, s) : len(joint.jpos) + min(0, s)]
        b = np.zeros((len(a), 7))
        b[:, :3] = joint.mpos[max(0, -s) : len(joint.mpos) + min(0, -s)]
        shifts[str(s)] = [float(v) for v in ((a - motors_to_joints(b)[:, :3]) / JOINT_PER_COUNT[:3]).std(axis=0)]
    parts = {}
    for name, part in (("fit", fit), ("check", check)):
        real = statistics(joint.mpos[part], joint.jpos[part], joint.mvel[part], joint.jvel[part])
        parts[name] = {"real": real}
        for sensor in (EXACT, UIUC_2015_SENSOR):
            parts[name][sensor.name] = statistics(*twin_columns(joint.mpos[part], sensor))
    return {
        "command": "python -m experiments.cli.sensorfit --json results/sensor_fit.json",
        "rows": {"fit": f"1-{HALF}", "check": f"{HALF + 1}-{len(joint.jpos)}"},
        "fitted": {
            "coupling": coupling,
            "coupling_twin": {"tr1": float(TRANSMISSION[0]), "tr2": float(TRANSMISSION[1]), "tr4": float(TRANSMISSION[2])},
            "encoder_cpr_comb_r": cpr_scan,
            "filter_corner_hz_comb_r": corner_scan,
            "filter_corner_best_hz": int(max(corner_scan, key=corner_scan.get)),
            "comb_phase_real": phase_real,
            "comb_phase_twin_offset0": phase_twin,
            "encoder_offset_counts_mod_1_8": offset,
        },
        "checks": {
            "dac_is_trunc_of_logged_tau": trunc_agree,
            "coupling_sd_by_row_shift_of_jpos": shifts,
        },
        "statistics": parts,
        "sensor_in_code": {"coupling": list(UIUC_2015_SENSOR.coupling or ()),
                           "encoder_offset_counts": UIUC_2015_SENSOR.encoder_offset_counts},
    }
