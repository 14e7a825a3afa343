"""Detector windows: 30 frames of the paper's 19 channels, and their frozen normalisation.

The one home of the window definition (docs/design.md). A window is cut from telemetry at its
log's own row rate after plain subsampling into frames: every ``DECIMATION``-th row (5, the
paper's step), **no anti-alias filter**, as in the paper; the time base is twin.timebase (a
window lasts 30 x 5 rows: 227 ms at the paper's assumed 660 rows/s, 1.5 s at 100). Channels of
``WindowSet.x`` (SI units, not degrees: normalisation makes the scale irrelevant, and SI is the
code's unit everywhere else):

- 0..7   reported joint positions in the log's gold-array order (twin.transmission.LOG_SLOT),
         rad, insertion (slot 2) in m; slot 3 is the unused joint and is constant zero;
- 8..15  capstan torques in the same order, Nm (slot 11 zero);
- 16..18 first difference of J1-J3 (shoulder, elbow, insertion) computed inside the window from
         the (possibly attacked) reported positions, rad or m per frame; the first frame's
         difference is 0, so a window is self-contained and nothing outside it leaks in.

``WindowSet.aux`` holds channels beyond the paper's 19, so the learned detector's input stays
exactly the paper's (``AUX_CHANNELS``):

- 0..2   desired J1-J3 positions (jpos_d), rad, m: the tracking-error detector;
- 3..9   motor angles (mpos) in the twin's joint order (twin.transmission.MOTORS), motor rad;
- 10..12 the log's tip position (``pos``, Telemetry.tip: FK of the encoder-derived joints) x, y, z
         in frame 0, m. With 3..9 these are the log's redundant copies of the reported joints, which
         the consistency detector (detectors.consistency) checks jpos against.
- 13..15 the logged motor velocities (mvel) of the positioning motors (shoulder, elbow, insertion),
         motor rad/s: the software's 1 ms difference of its angle estimate;
- 16..18 the logged motor set points (mpos_d) of the same motors, motor rad. With 3..5, 13..15 and
         the torques these are every input of the positioning joints' control law, which the
         control-law detector (detectors.control_law) recomputes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from twin.injection import Injection
from twin.kinematics import tip_mm_per_unit
from twin.telemetry import Telemetry
from twin.timebase import DECIMATION, WINDOW_FRAMES, frame_rate
from twin.transmission import JOINTS, LOG_SLOT, MOTORS, POSITIONING

#: Frames per window (twin.timebase.WINDOW_FRAMES, the paper's 30).
WINDOW = WINDOW_FRAMES
#: Frames after the window end over which the regression target (tip displacement) is taken.
HORIZON = 20
#: Default stride between window starts, frames (adjacent windows overlap by 25 of 30).
STRIDE = 5

_GOLD = ("shoulder", "elbow", "insertion", "unused", "roll", "wrist", "jaw_1", "jaw_2")
#: Names of the 19 paper channels of ``WindowSet.x``.
CHANNELS: tuple[str, ...] = (
    tuple(f"jpos_{g}" for g in _GOLD) + tuple(f"tau_{g}" for g in _GOLD) + tuple(f"dq_{JOINTS[j]}" for j in POSITIONING)
)
#: Names of the extra channels of ``WindowSet.aux`` (module docstring): desired positions of J1-J3
#: (rad, m), motor angles (motor rad), the logged tip position (m).
AUX_CHANNELS: tuple[str, ...] = (
    tuple(f"jpos_d_{JOINTS[j]}" for j in POSITIONING) + tuple(f"mpos_{m}" for m in MOTORS) + ("tip_x", "tip_y", "tip_z")
    + tuple(f"mvel_{MOTORS[j]}" for j in POSITIONING) + tuple(f"mpos_d_{MOTORS[j]}" for j in POSITIONING)
)
#: Where the motor angles (7, twin order), the logged tip (3), the positioning motors' logged
#: velocities (3) and set points (3) lie in ``WindowSet.aux``.
AUX_MPOS = slice(len(POSITIONING), len(POSITIONING) + len(MOTORS))
AUX_TIP = slice(AUX_MPOS.stop, AUX_MPOS.stop + 3)
AUX_MVEL = slice(AUX_TIP.stop, AUX_TIP.stop + len(POSITIONING))
AUX_MPOS_D = slice(AUX_MVEL.stop, AUX_MVEL.stop + len(POSITIONING))
N_CHANNELS = len(CHANNELS)
#: The Telemetry fields windows are cut from (``x`` and ``aux``): what a reader of a real log must
#: read for the window detectors (experiments.monitor, the campaign's real-log sessions).
WINDOW_FIELDS: tuple[str, ...] = ("jpos", "jpos_d", "tau", "tip", "mpos", "mvel", "mpos_d")


def position_channel(joint: int) -> int:
    """Index in ``x`` of twin joint ``joint``'s reported position."""
    return LOG_SLOT[joint]


def torque_channel(joint: int) -> int:
    """Index in ``x`` of motor ``joint``'s capstan torque."""
    return len(_GOLD) + LOG_SLOT[joint]


def desired_channel(joint: int) -> int | None:
    """Index in ``aux`` of twin joint ``joint``'s desired position (None for joints other than J1-J3)."""
    return POSITIONING.index(joint) if joint in POSITIONING else None


def reported_joints(x: np.ndarray) -> np.ndarray:
    """Twin joint positions (..., 7), rad and m, of windows' frames ``x`` (..., 19): the position
    channels in twin order."""
    return np.asarray(x, float)[..., list(LOG_SLOT)]


def difference_channel(joint: int) -> int | None:
    """Index in ``x`` of the first difference of ``joint`` (None for joints other than J1-J3)."""
    return 2 * len(_GOLD) + joint if joint in POSITIONING else None


def frame_time(frame: int | np.ndarray, row_rate_hz: float, t0: float = 0.0) -> np.ndarray | float:
    """Nominal time (s) of frame ``frame`` of a log at ``row_rate_hz`` rows/s whose first row is at ``t0``."""
    return t0 + np.asarray(frame) / frame_rate(row_rate_hz)


def draw_onset(start_frame: int, rng: np.random.Generator, row_rate_hz: float, t0: float = 0.0) -> float:
    """An injection onset (s) drawn uniformly from the middle third of the window starting at
    frame ``start_frame`` (frames start+10 .. start+20) of a log at ``row_rate_hz``, docs/design.md."""
    third = WINDOW // 3
    lo = frame_time(start_frame + third, row_rate_hz, t0)
    return float(rng.uniform(lo, frame_time(start_frame + 2 * third, row_rate_hz, t0)))


def window_end_time(start_frame: int, row_rate_hz: float, t0: float = 0.0) -> float:
    """Time (s) of the last frame of the window starting at ``start_frame`` (a ramp's ``end``)."""
    return float(frame_time(start_frame + WINDOW - 1, row_rate_hz, t0))


def to_frames(tel: Telemetry) -> Telemetry:
    """The log's detector frames: every ``DECIMATION``-th row (no anti-alias filter, as in the paper)."""
    return tel.decimate(DECIMATION)


@dataclass(frozen=True)
class WindowSet:
    """Windows and what is known about them; every array's first dimension is the window count n.

    x (n, 30, 19) float32: the paper's channels (module docstring); aux (n, 30, 19) float32: desired
    J1-J3 positions (rad, m), motor angles (rad), logged tip (m), positioning motors' velocities
    (rad/s) and set points (rad) (``AUX_CHANNELS``); session (n,)
    int or str ids; t_start (n,) s: time of the first frame; label (n,) int: 0 clean, 1 injected
    (the window holds a corrupted frame).
    Metadata (clean windows: 0, "" or -1): joint (n,) int the injected twin joint; magnitude
    (n,) the injected number (rad, m, or capstan Nm for B); deviation (n,) the realised peak
    |attacked - clean| reported-joint deviation in the window (RMS over the corrupted frames for
    noise), joint units; deviation_deg the same in degrees (NaN on insertion); deviation_mm the
    same at the tip via tip_mm_per_unit at the window's pose; point, pattern (n,) str.
    target (n, 3): tip displacement (m, frame 0) from the window's last frame to HORIZON frames
    later, NaN where the telemetry ends first. Deviations are NaN when no clean reference was given.
    """

    x: np.ndarray
    aux: np.ndarray
    session: np.ndarray
    t_start: np.ndarray
    label: np.ndarray
    joint: np.ndarray
    magnitude: np.ndarray
    deviation: np.ndarray
    deviation_deg: np.ndarray
    deviation_mm: np.ndarray
    point: np.ndarray
    pattern: np.ndarray
    target: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.x)
        if np.shape(self.x)[1:] != (WINDOW, N_CHANNELS):
            raise ValueError(f"WindowSet.x: expected (n, {WINDOW}, {N_CHANNELS}), got {np.shape(self.x)}")
        if np.shape(self.aux) != (n, WINDOW, len(AUX_CHANNELS)):
            raise ValueError(f"WindowSet.aux: expected ({n}, {WINDOW}, {len(AUX_CHANNELS)}), got {np.shape(self.aux)}")
        if np.shape(self.target) != (n, 3):
            raise ValueError(f"WindowSet.target: expected ({n}, 3), got {np.shape(self.target)}")
        for f in fields(self):
            if f.name not in ("x", "aux", "target") and np.shape(getattr(self, f.name)) != (n,):
                raise ValueError(f"WindowSet.{f.name}: expected shape ({n},), got {np.shape(getattr(self, f.name))}")
        if not np.isin(self.label, (0, 1)).all():
            raise ValueError("WindowSet.label must be 0 (clean) or 1 (injected)")

    def __len__(self) -> int:
        return len(self.x)

    def take(self, index: np.ndarray | slice) -> WindowSet:
        """The windows at ``index`` (an index or boolean array, or a slice)."""
        return replace(self, **{f.name: getattr(self, f.name)[index] for f in fields(self)})


def window_set(
    x: np.ndarray,
    session: np.ndarray,
    t_start: np.ndarray,
    label: np.ndarray | None = None,
    aux: np.ndarray | None = None,
    **meta: np.ndarray,
) -> WindowSet:
    """A WindowSet from arrays (e.g. windows injected analytically, the paper's way); missing
    metadata takes the clean defaults (joint -1, magnitude and deviations 0, point/pattern "",
    aux zero, target NaN)."""
    n = len(x)
    base: dict[str, Any] = {
        "label": np.zeros(n, np.int64) if label is None else np.asarray(label, np.int64),
        "aux": np.zeros((n, WINDOW, len(AUX_CHANNELS)), np.float32) if aux is None else np.asarray(aux, np.float32),
        "joint": np.full(n, -1),
        "magnitude": np.zeros(n),
        "deviation": np.zeros(n),
        "deviation_deg": np.zeros(n),
        "deviation_mm": np.zeros(n),
        "point": np.full(n, "", dtype=object),
        "pattern": np.full(n, "", dtype=object),
        "target": np.full((n, 3), np.nan),
    }
    unknown = set(meta) - set(base)
    if unknown:
        raise ValueError(f"window_set: unknown fields {sorted(unknown)}")
    base.update({k: np.asarray(v) for k, v in meta.items()})
    return WindowSet(x=np.asarray(x, np.float32), session=np.asarray(session), t_start=np.asarray(t_start, float), **base)


def concat(sets: Sequence[WindowSet]) -> WindowSet:
    """One WindowSet holding the windows of ``sets`` in order."""
    if not sets:
        raise ValueError("concat needs at least one WindowSet")
    return WindowSet(**{f.name: np.concatenate([getattr(s, f.name) for s in sets]) for f in fields(WindowSet)})


def _starts(n_frames: int, stride: int, starts: np.ndarray | None) -> np.ndarray:
    if stride < 1:
        raise ValueError(f"window stride must be >= 1 frame, got {stride}")
    if starts is None:
        return np.arange(0, n_frames - WINDOW + 1, stride, dtype=np.int64)
    starts = np.asarray(starts, np.int64)
    if starts.size and (starts.min() < 0 or starts.max() + WINDOW > n_frames):
        raise ValueError(f"window starts must lie in 0..{n_frames - WINDOW} (frames: every {DECIMATION}th log row)")
    return starts


def _channels(f: Telemetry) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame paper channels (without differences) and aux channels: (n, 16), (n, 19)."""
    n = len(f)
    gold = np.zeros((n, 2 * len(_GOLD)))
    slots = np.asarray(LOG_SLOT)
    gold[:, slots] = f.jpos
    gold[:, len(_GOLD) + slots] = f.tau
    pos = list(POSITIONING)
    return gold, np.hstack([f.jpos_d[:, pos], f.mpos, f.tip, f.mvel[:, pos], f.mpos_d[:, pos]])


def _gather(a: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Windows (k, WINDOW, ...) of per-frame array ``a`` at ``starts``."""
    return a[starts[:, None] + np.arange(WINDOW)]


def _target(tip: np.ndarray, starts: np.ndarray) -> np.ndarray:
    last = starts + WINDOW - 1
    ok = last + HORIZON < len(tip)
    out = np.full((len(starts), 3), np.nan)
    out[ok] = tip[last[ok] + HORIZON] - tip[last[ok]]
    return out


def _deviation(
    attacked: np.ndarray, clean: np.ndarray, corrupted: np.ndarray, pose: np.ndarray, joint: int, pattern: str
) -> tuple[np.ndarray, np.ndarray]:
    """Per-window realised deviation (joint units) and its tip displacement (mm)."""
    d = np.where(corrupted, attacked - clean, 0.0)
    rms = np.sqrt((d**2).sum(axis=1) / np.maximum(corrupted.sum(axis=1), 1))
    dev = rms if pattern == "noise" else np.abs(d).max(axis=1)
    return dev, tip_mm_per_unit(pose)[:, joint] * dev


def make_windows(
    tel: Telemetry,
    session: int | str,
    stride: int = STRIDE,
    *,
    clean: Telemetry | None = None,
    injection: Injection | None = None,
    starts: np.ndarray | None = None,
) -> WindowSet:
    """Windows of ``tel`` (rows of a log at its own rate) for one session.

    ``starts`` (frame indices: every ``DECIMATION``-th row) picks windows; otherwise every ``stride`` frames. With an
    ``injection`` a window is labelled 1 when it holds a frame at or after the onset; ``clean``
    (the same trial without the injection, same timestamps) gives the realised deviation.
    """
    f = to_frames(tel)
    idx = _starts(len(f), stride, starts)
    gold, aux = _channels(f)
    x = np.zeros((len(idx), WINDOW, N_CHANNELS))
    x[:, :, : gold.shape[1]] = _gather(gold, idx)
    pos = x[:, :, [position_channel(j) for j in POSITIONING]]
    x[:, 1:, 2 * len(_GOLD) :] = np.diff(pos, axis=1)
    meta = {} if injection is None else _injection_meta(f, clean, injection, idx)
    return window_set(
        x,
        session=np.full(len(idx), session),
        t_start=f.time[idx].astype(float),
        aux=_gather(aux, idx),
        target=_target(f.tip, idx),
        **meta,
    )


def _injection_meta(f: Telemetry, clean: Telemetry | None, inj: Injection, idx: np.ndarray) -> dict[str, Any]:
    times = _gather(f.time, idx)
    corrupted = times >= inj.onset - 1e-12
    label = corrupted.any(axis=1).astype(np.int64)
    k = len(idx)
    dev = mm = np.full(k, np.nan)
    if clean is not None:
        c = to_frames(clean)
        if len(c) != len(f) or not np.allclose(c.time, f.time):
            raise ValueError("the clean reference must have the attacked telemetry's timestamps")
        first = idx + np.where(label == 1, np.argmax(corrupted, axis=1), 0)
        dev, mm = _deviation(
            _gather(f.jpos[:, inj.joint], idx), _gather(c.jpos[:, inj.joint], idx), corrupted, c.jpos[first], inj.joint,
            inj.pattern,
        )
        dev, mm = dev * label, mm * label
    rotary = inj.joint != 2
    return {
        "label": label,
        "joint": np.where(label == 1, inj.joint, -1),
        "magnitude": np.where(label == 1, inj.magnitude, 0.0),
        "deviation": dev,
        "deviation_deg": np.degrees(dev) if rotary else np.where(label == 1, np.nan, 0.0),
        "deviation_mm": mm,
        "point": np.where(label == 1, inj.point, "").astype(object),
        "pattern": np.where(label == 1, inj.pattern, "").astype(object),
    }


@dataclass(frozen=True)
class Normalizer:
    """Per-channel affine normalisation (x - mean) / std, fitted once and then frozen.

    ``mean`` and ``std`` have one entry per channel (the last axis of the data, in its units);
    a constant channel gets std 1. Applying never recomputes the statistics.
    """

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self) -> None:
        mean = np.array(self.mean, dtype=float)
        std = np.array(self.std, dtype=float)
        if mean.ndim != 1 or mean.shape != std.shape or not (np.isfinite(mean).all() and (std > 0).all()):
            raise ValueError("Normalizer: mean and std must be 1-D, the same length, finite, and std > 0")
        mean.setflags(write=False)
        std.setflags(write=False)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "std", std)

    @classmethod
    def fit(cls, data: np.ndarray, eps: float = 1e-12) -> Normalizer:
        """Statistics of ``data`` (..., channels) over every axis but the last; NaN entries ignored."""
        flat = np.asarray(data, float).reshape(-1, np.shape(data)[-1])
        finite = np.isfinite(flat)
        if not finite.any(axis=0).all():
            raise ValueError("Normalizer.fit: a channel has no finite samples")
        flat = np.where(finite, flat, np.nan)
        mean, std = np.nanmean(flat, axis=0), np.nanstd(flat, axis=0)
        return cls(mean, np.where(std > eps * np.maximum(1.0, np.abs(mean)), std, 1.0))

    def apply(self, data: np.ndarray) -> np.ndarray:
        """(data - mean) / std along the last axis."""
        if np.shape(data)[-1] != len(self.mean):
            raise ValueError(f"Normalizer: data has {np.shape(data)[-1]} channels, fitted on {len(self.mean)}")
        return (np.asarray(data) - self.mean) / self.std

    def invert(self, data: np.ndarray) -> np.ndarray:
        """The inverse of ``apply``."""
        return np.asarray(data) * self.std + self.mean

    def to_dict(self) -> dict[str, list[float]]:
        """Plain lists, for saving beside a model."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Sequence[float]]) -> Normalizer:
        """Inverse of ``to_dict``."""
        return cls(np.asarray(d["mean"], float), np.asarray(d["std"], float))
