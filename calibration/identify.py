"""Servo identification from telemetry: lead, ARX, DC gain, ETFE, validation tests, torque fit.

Works on any ``Telemetry`` at its own log rate (the twin's or the robot's). Positioning joints
J1-J3 only. Everything is in frames of the log rate unless a name says otherwise; positions
are SI (rad, m). The ARX form is the paper's:

    y[t] = sum_{i=1..na} a_i y[t-i] + sum_{j=0..nb} b_j u[t-d-j],  u = jpos_d, y = jpos.

Validation follows Ljung (System Identification, ch. 16): residual whiteness and residual-input
independence, each a portmanteau test at the 1 % level over ``VALIDATION_LAGS`` lags.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import signal, stats

from twin.analytic import AnalyticModel, JointModel
from twin.telemetry import Telemetry
from twin.timebase import DECIMATION, common_rate

VALIDATION_LAGS = 25  #: lags of the whiteness and cross-correlation tests
#: fewest log rows the identification accepts (an ARX of the paper's orders has 11 parameters;
#: 1000 rows are 10 s at 100 rows/s)
MIN_FRAMES = 1000
MOTION_SD_MIN = {0: np.radians(0.05), 1: np.radians(0.05), 2: 0.5e-3}  #: a joint "moves" above this SD of jpos_d


class IdentificationError(ValueError):
    """The data cannot support the identification asked for."""


@dataclass(frozen=True)
class ArxFit:
    """An ARX model y[t] = sum a_i y[t-i] + sum b_j u[t-d-j] and its held-out quality."""

    na: int
    nb: int
    delay: int
    a: tuple[float, ...]
    b: tuple[float, ...]
    r2_position: float
    r2_displacement: float

    @property
    def dc_gain(self) -> float:
        """sum(b) / (1 - sum(a))."""
        return float(np.sum(self.b) / (1.0 - np.sum(self.a)))

    def predict(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One-step-ahead predictions for t = start..n-1 (start = max(na, delay + nb))."""
        phi = _regressors(y, u, self.na, self.nb, self.delay)
        return phi @ np.concatenate([self.a, self.b])

    def step_response(self, frames: int = 400) -> np.ndarray:
        """Response to a unit step of u at frame 0, from rest."""
        y = np.zeros(frames)
        u = np.ones(frames)
        for t in range(frames):
            acc = sum(self.a[i] * y[t - 1 - i] for i in range(self.na) if t - 1 - i >= 0)
            acc += sum(self.b[j] * u[t - self.delay - j] for j in range(self.nb + 1) if t - self.delay - j >= 0)
            y[t] = acc
        return y

    def rise90_frames(self, frames: int = 2000) -> int | None:
        """Frames from the step until the response first reaches 90 % of the DC gain."""
        y = self.step_response(frames)
        hit = np.flatnonzero(y >= 0.9 * self.dc_gain)
        return int(hit[0]) if len(hit) else None

    def frequency_response(self, f_hz: np.ndarray, rate_hz: float) -> np.ndarray:
        """Complex response B(z) z^-d / A(z) at frequencies ``f_hz``."""
        z = np.exp(1j * 2 * np.pi * np.asarray(f_hz) / rate_hz)
        num = sum(b * z ** (-(self.delay + j)) for j, b in enumerate(self.b))
        den = 1 - sum(a * z ** (-(i + 1)) for i, a in enumerate(self.a))
        return num / den


def _regressors(y: np.ndarray, u: np.ndarray, na: int, nb: int, delay: int) -> np.ndarray:
    start = max(na, delay + nb)
    n = len(y)
    cols = [y[start - i : n - i] for i in range(1, na + 1)]
    cols += [u[start - delay - j : n - delay - j] for j in range(nb + 1)]
    return np.column_stack(cols)


def r_squared(actual: np.ndarray, predicted: np.ndarray) -> float:
    """Coefficient of determination of ``predicted`` for ``actual`` (NaN when ``actual`` is constant)."""
    ss = np.sum((actual - actual.mean()) ** 2)
    return float(1 - np.sum((actual - predicted) ** 2) / ss) if ss > 0 else float("nan")


def fit_arx(train: list[tuple[np.ndarray, np.ndarray]], na: int, nb: int, delay: int) -> np.ndarray:
    """Least-squares ARX coefficients (a..., b...) over several (y, u) segments."""
    phi = np.vstack([_regressors(y, u, na, nb, delay) for y, u in train])
    start = max(na, delay + nb)
    target = np.concatenate([y[start:] for y, _ in train])
    # Positions sit far from zero; centring the columns would change the model, so scale only.
    scale = np.maximum(np.abs(phi).max(axis=0), 1e-12)
    theta, *_ = np.linalg.lstsq(phi / scale, target, rcond=None)
    return theta / scale


def evaluate_arx(theta: np.ndarray, na: int, nb: int, delay: int, held_out: list[tuple[np.ndarray, np.ndarray]]) -> ArxFit:
    """Held-out R^2 of one-step predictions, on positions and on per-frame displacements."""
    start = max(na, delay + nb)
    pred = np.concatenate([_regressors(y, u, na, nb, delay) @ theta for y, u in held_out])
    actual = np.concatenate([y[start:] for y, _ in held_out])
    prev = np.concatenate([y[start - 1 : -1] for y, _ in held_out])
    return ArxFit(na, nb, delay, tuple(theta[:na]), tuple(theta[na:]), r_squared(actual, pred),
                  r_squared(actual - prev, pred - prev))


def select_arx(
    train: list[tuple[np.ndarray, np.ndarray]],
    held_out: list[tuple[np.ndarray, np.ndarray]],
    orders: tuple[range, range, range] = (range(1, 9), range(0, 7), range(0, 11)),
) -> ArxFit:
    """Orders and delay that maximise the held-out displacement R^2 (ties: fewest parameters)."""
    best: ArxFit | None = None
    for na in orders[0]:
        for nb in orders[1]:
            for delay in orders[2]:
                fit = evaluate_arx(fit_arx(train, na, nb, delay), na, nb, delay, held_out)
                if best is None or fit.r2_displacement > best.r2_displacement + 1e-6:
                    best = fit
    assert best is not None
    return best


def fixed_arx(train: list[tuple[np.ndarray, np.ndarray]], held_out: list[tuple[np.ndarray, np.ndarray]],
              na: int = 6, nb: int = 4, delay: int | None = None) -> ArxFit:
    """ARX of fixed orders (the paper's na=6, nb=4); the delay chosen on held-out data if None."""
    delays = range(0, 11) if delay is None else [delay]
    fits = [evaluate_arx(fit_arx(train, na, nb, d), na, nb, d, held_out) for d in delays]
    return max(fits, key=lambda f: f.r2_displacement)


def lead_frames(u: np.ndarray, y: np.ndarray, time: np.ndarray | None = None, max_lag: int = 60) -> tuple[int, float]:
    """Lead of u over y (frames) at the cross-correlation peak of their velocities, and the
    reduction of the tracking-residual SD that aligning by it brings (fraction).

    Velocities are per-frame displacements over the frames' own time steps (``time``, s): a log
    resampled from the 1 kHz stream has rows 1 or 2 ms apart, and raw displacements would carry
    that pattern into both signals and into their correlation.
    """
    dt = np.diff(time) if time is not None else 1.0
    du, dy = np.diff(u) / dt, np.diff(y) / dt
    du, dy = du - du.mean(), dy - dy.mean()
    n = len(du)
    cc = [np.dot(du[: n - lag], dy[lag:]) / (n - lag) for lag in range(max_lag + 1)]
    lag = int(np.argmax(cc))
    before = np.std(u - y)
    after = np.std(u[: len(u) - lag] - y[lag:]) if lag else before
    return lag, float(1 - after / before) if before > 0 else float("nan")


def portmanteau(x: np.ndarray, z: np.ndarray | None = None, lags: int = VALIDATION_LAGS) -> tuple[float, bool]:
    """Ljung-Box style test: autocorrelation of x (or cross-correlation of x with z) at lags
    1..``lags``; returns (p-value, passes at the 1 % level)."""
    x = (x - x.mean()) / (x.std() or 1.0)
    n = len(x)
    if z is None:
        r = np.array([np.dot(x[:-k], x[k:]) / n for k in range(1, lags + 1)])
        q = n * (n + 2) * np.sum(r**2 / (n - np.arange(1, lags + 1)))
        dof = lags
    else:
        z = (z - z.mean()) / (z.std() or 1.0)
        r = np.array([np.dot(z[: n - k], x[k:]) / n for k in range(0, lags + 1)])
        q = n * np.sum(r**2)
        dof = lags + 1
    p = float(stats.chi2.sf(q, dof))
    return p, p > 0.01


def etfe(u: np.ndarray, y: np.ndarray, rate_hz: float, f_hz: tuple[float, ...] = (1.0, 10.0)) -> dict[str, float]:
    """Empirical transfer function |Pyu / Puu| (Welch) and coherence at frequencies ``f_hz``."""
    nper = int(min(len(u) // 4, 8 * rate_hz))
    f, puu = signal.welch(u, fs=rate_hz, nperseg=nper, detrend="linear")
    _, puy = signal.csd(u, y, fs=rate_hz, nperseg=nper, detrend="linear")
    _, coh = signal.coherence(u, y, fs=rate_hz, nperseg=nper, detrend="linear")
    out = {}
    for fq in f_hz:
        k = int(np.argmin(np.abs(f - fq)))
        out[f"etfe_mag_{fq:g}hz"] = float(np.abs(puy[k] / puu[k]))
        out[f"coherence_{fq:g}hz"] = float(coh[k])
        out[f"freq_{fq:g}hz"] = float(f[k])
    return out


@dataclass(frozen=True)
class TorqueMotionFit:
    """Next per-frame displacement against torque (detector frames): dq[t+1] = slope * tau[t] + intercept."""

    slope: float
    intercept: float
    r2: float
    residual_sd: float  #: SD of dq[t+1] - (slope tau[t] + intercept), joint units per frame
    displacement_sd: float = float("nan")  #: SD of the per-frame displacement dq itself, joint units


def torque_motion(segments: list[tuple[np.ndarray, np.ndarray]]) -> TorqueMotionFit:
    """Least-squares fit of the paper's torque-to-motion relation on (jpos, tau) segments of detector frames.

    The displacement dq[t+1] = q[t+1] - q[t] is paired with tau[t]; segments are not joined.
    """
    dq = np.concatenate([np.diff(q) for q, _ in segments])
    x = np.concatenate([tau[:-1] for _, tau in segments])
    a, b = np.polyfit(x, dq, 1)
    res = dq - (a * x + b)
    return TorqueMotionFit(float(a), float(b), r_squared(dq, a * x + b), float(res.std()), float(dq.std()))


def split_sessions(sessions: list[Telemetry], fraction: float = 0.7) -> tuple[list[Telemetry], list[Telemetry]]:
    """Train / held-out split by session; with one session, its first ``fraction`` and the rest
    (the only split a single log allows: stated in the output)."""
    if len(sessions) >= 2:
        cut = max(1, int(round(len(sessions) * fraction)))
        cut = min(cut, len(sessions) - 1)
        return sessions[:cut], sessions[cut:]
    tel = sessions[0]
    n = int(len(tel) * fraction)
    return [tel.take(slice(0, n))], [tel.take(slice(n, None))]


@dataclass(frozen=True)
class FrequencyCheck:
    """|H| of the ARX against the empirical transfer function (ETFE) of the held-out data, and
    their coherence, at 1 and 10 Hz (unitless gains; joint units per joint unit)."""

    arx_mag_1hz: float
    arx_mag_10hz: float
    etfe_mag_1hz: float
    etfe_mag_10hz: float
    coherence_1hz: float
    coherence_10hz: float


@dataclass(frozen=True)
class JointIdentification:
    """One positioning joint's identification (``joint`` counts from 1). A joint whose command
    does not move has only ``status``; the other fields are None for it (``identified``)."""

    joint: int
    status: str
    lead_frames: int | None = None  #: rows of the log by which jpos_d leads jpos
    lead_residual_reduction: float | None = None  #: fraction of the tracking-residual SD the lead removes
    arx: ArxFit | None = None
    dc_gain_step: float | None = None  #: the ARX's unit-step response after 4000 rows
    rise90_frames: int | None = None  #: rows from the step to 90 % of the DC gain (None: never)
    etfe: FrequencyCheck | None = None
    whiteness_ok: bool | None = None
    whiteness_p: float | None = None
    input_independence_ok: bool | None = None
    input_independence_p: float | None = None
    torque_motion: TorqueMotionFit | None = None  #: on the detector frames
    lead_ok: bool | None = None  #: whether aligning by the lead reduces the tracking residual

    @property
    def identified(self) -> bool:
        """Whether the joint moved enough to be identified."""
        return self.arx is not None

    def to_json(self) -> dict[str, Any]:
        """The joint's entry of ``raven2-twin identify``'s JSON, keys in today's order."""
        if self.arx is None:
            return {"joint": self.joint, "status": self.status}
        fit = self.arx
        return {"joint": self.joint, "lead_frames": self.lead_frames, "lead_residual_reduction": self.lead_residual_reduction,
                "arx": {"na": fit.na, "nb": fit.nb, "delay": fit.delay, "r2_position": fit.r2_position,
                        "r2_displacement": fit.r2_displacement, "dc_gain": fit.dc_gain, "dc_gain_step": self.dc_gain_step,
                        "rise90_frames": self.rise90_frames, "a": list(fit.a), "b": list(fit.b)},
                "etfe": asdict(self.etfe) if self.etfe is not None else None,
                "whiteness_ok": self.whiteness_ok, "whiteness_p": self.whiteness_p,
                "input_independence_ok": self.input_independence_ok, "input_independence_p": self.input_independence_p,
                "torque_motion": asdict(self.torque_motion) if self.torque_motion is not None else None,
                "lead_ok": self.lead_ok, "status": self.status}


@dataclass(frozen=True)
class Identification:
    """``identification``'s result: J1-J3 of sessions at one row rate (rows/s); frame counts are rows of these logs."""

    rate_hz: float
    frames: int  #: rows over all sessions
    torque_fit_rate_hz: float  #: rows/s of the detector frames the torque fit ran on
    sessions: int
    split: str  #: how the held-out data was chosen
    joints: tuple[JointIdentification, ...]

    def to_json(self) -> dict[str, Any]:
        """The JSON of ``raven2-twin identify`` (before its ``files`` and ``units``), keys in today's order."""
        return {"rate_hz": self.rate_hz, "frames": self.frames, "torque_fit_rate_hz": self.torque_fit_rate_hz,
                "sessions": self.sessions, "split": self.split, "joints": [j.to_json() for j in self.joints]}

    def signatures(self) -> dict[tuple[str, int], float | None]:
        """The calibration signatures of this identification, keyed by (name, joint)
        (calibration.targets.signatures_of, which reads them from the JSON form)."""
        from calibration.targets import signatures_of

        return signatures_of(self.to_json())

    def analytic_model(self, torque_logging: str = "execution") -> AnalyticModel:
        """The paper's analytic construction (twin.analytic.AnalyticModel) of the identified joints:
        each one's ARX and torque-to-motion slope at this identification's row rate; joints that
        could not be identified are left out."""
        joints = {}
        for j in self.joints:
            if j.arx is None:
                continue
            if j.torque_motion is None:
                raise ValueError(f"J{j.joint}: an ARX but no torque-to-motion fit, so no analytic model")
            joints[j.joint - 1] = JointModel(tuple(j.arx.a), tuple(j.arx.b), int(j.arx.delay), float(j.torque_motion.slope))
        return AnalyticModel(float(self.rate_hz), joints, torque_logging)


def identification(sessions: list[Telemetry], na: int | None = 6, nb: int | None = 4,
                   decimate: int | None = None) -> Identification:
    """Identify J1-J3 from sessions at one log rate.

    With ``na``/``nb`` given (default: the paper's 6 and 4) the orders are fixed and only the
    delay is chosen on held-out data; with None both are chosen on held-out data. The torque
    fit runs on the log's detector frames, its rows decimated by ``decimate`` (default: the paper's
    ``twin.timebase.DECIMATION``). Any row rate is accepted; every frame count is in rows of these logs.
    """
    if not sessions:
        raise IdentificationError("no sessions to identify")
    try:
        rate = common_rate([s.rate_hz for s in sessions], "identify")
    except ValueError as exc:
        raise IdentificationError(str(exc)) from None
    frames = sum(len(s) for s in sessions)
    if frames < MIN_FRAMES:
        raise IdentificationError(f"{frames} frames is too short to identify (need at least {MIN_FRAMES})")
    train, held = split_sessions(sessions)
    factor = DECIMATION if decimate is None else int(decimate)
    if factor < 1:
        raise IdentificationError(f"decimation must be a whole number of rows >= 1, got {decimate}")
    joints = []
    for j in range(3):
        u_all = np.concatenate([s.jpos_d[:, j] for s in sessions])
        if np.std(u_all) < MOTION_SD_MIN[j]:
            joints.append(JointIdentification(j + 1, "not identifiable: the joint's command does not move (SD below "
                                              f"{MOTION_SD_MIN[j]:.3g}); no ARX, lead or gain is reported"))
            continue
        leads = [lead_frames(s.jpos_d[:, j], s.jpos[:, j], s.time) for s in sessions]
        weights = np.array([len(s) for s in sessions], float)
        lead = int(np.round(np.average([lag for lag, _ in leads], weights=weights)))
        reduction = float(np.average([r for _, r in leads], weights=weights))
        tr = [(s.jpos[:, j], s.jpos_d[:, j]) for s in train]
        ho = [(s.jpos[:, j], s.jpos_d[:, j]) for s in held]
        fit = select_arx(tr, ho) if na is None or nb is None else fixed_arx(tr, ho, na, nb)
        rise = fit.rise90_frames()
        step = float(fit.step_response(4000)[-1])
        u_h = np.concatenate([s.jpos_d[:, j] for s in held])
        y_h = np.concatenate([s.jpos[:, j] for s in held])
        spectra = etfe(u_h, y_h, rate)
        h = fit.frequency_response(np.array([1.0, 10.0]), rate)
        freq = FrequencyCheck(float(abs(h[0])), float(abs(h[1])), spectra["etfe_mag_1hz"], spectra["etfe_mag_10hz"],
                              spectra["coherence_1hz"], spectra["coherence_10hz"])
        res = np.concatenate([y[max(fit.na, fit.delay + fit.nb):] - fit.predict(y, u) for y, u in ho])
        u_res = np.concatenate([np.diff(u)[max(fit.na, fit.delay + fit.nb) - 1:] for _, u in ho])
        p_white, white = portmanteau(res)
        p_cross, cross = portmanteau(res, u_res)
        dec = [s.decimate(factor) for s in sessions]
        tm = torque_motion([(d.jpos[:, j], d.tau[:, j]) for d in dec])
        # a lead that makes the aligned residual worse is not a servo lag (on smooth commands the
        # velocity cross-correlation can lock onto friction-delayed move onsets instead)
        lead_ok = bool(reduction > 0)
        problems = ([] if white and cross else ["ARX failed validation: do not trust it"]) + \
            ([] if lead_ok else ["aligning by the lead increases the tracking residual: the lead is not a "
                                 "servo lag on this motion"])
        joints.append(JointIdentification(
            j + 1, "; ".join(problems) or "ok", lead, reduction, fit, step, rise, freq, bool(white), p_white, bool(cross),
            p_cross, tm, lead_ok))
    return Identification(rate, int(frames), rate / factor, len(sessions),
                          "by session" if len(sessions) >= 2 else "single log: first 70 % / last 30 %", tuple(joints))
