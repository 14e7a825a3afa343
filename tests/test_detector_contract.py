"""The contract every registered detector keeps (detectors.base, detectors.registry), checked on
one small set of twin windows: refusal when unfitted, ``fit`` returning the fitted detector,
one finite score per window, the same scores from the same data and configuration, a save /
load round trip with the same scores, and a saved model refused by another detector type.
Session-scale detectors (the slow path) keep their interface's part: fit, statistic, alarm."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
from tiny import TINY

from detectors.base import Detector, NotFittedError, RowDetector, SessionDetector
from detectors.chunks import ChunkPoints
from detectors.registry import DETECTORS, REGISTRY
from detectors.windows import WindowSet, concat, make_windows
from twin.commands import teleop
from twin.injection import Injection
from twin.telemetry import resample_hold
from twin.trial import run_trials

#: The tests' tiny configuration: its row rate, session length and detector options; the
#: predictive network as small as the LSTM (two epochs of 8 units).
RATE = TINY.log_rate_hz
DURATION_S = TINY.duration_s
OPTIONS = {**TINY.detector_options, "predictive": TINY.detector_options["lstm"]}
WINDOW_DETECTORS = [n for n in DETECTORS if REGISTRY[n].scale == "window"]
SESSION_DETECTORS = [n for n in DETECTORS if REGISTRY[n].scale == "session"]
ROW_DETECTORS = [n for n in DETECTORS if REGISTRY[n].scale == "row"]  #: their contract: tests/test_full_rate.py


@functools.cache
def windows() -> WindowSet:
    """Clean windows of two teleop sessions and the windows of a third with a 1 deg C step on J1."""
    clean = [make_windows(resample_hold(run_trials(teleop(DURATION_S, seed=s), [None], threads=2)[0].clean, RATE), f"c{s}")
             for s in (1, 2)]
    step = Injection("C", "step", 0, float(np.radians(1.0)), 1.0)
    trial = run_trials(teleop(DURATION_S, seed=3), [step], threads=2)[0]
    attacked = make_windows(resample_hold(trial.attacked, RATE), "a3", clean=resample_hold(trial.clean, RATE),
                            injection=trial.injection)
    return concat([*clean, attacked])


def fitted(name: str) -> Detector:
    data = windows()
    return REGISTRY[name].fit(OPTIONS.get(name), data, data)  # type: ignore[return-value]


def test_every_registered_detector_is_under_contract():
    assert set(WINDOW_DETECTORS) | set(SESSION_DETECTORS) | set(ROW_DETECTORS) == set(REGISTRY)
    assert all(issubclass(REGISTRY[n].cls, RowDetector) for n in ROW_DETECTORS)
    assert all(issubclass(REGISTRY[n].cls, Detector) for n in WINDOW_DETECTORS)
    assert all(issubclass(REGISTRY[n].cls, SessionDetector) for n in SESSION_DETECTORS)


def test_the_windows_hold_both_labels():
    assert set(np.unique(windows().label)) == {0, 1}


@pytest.mark.parametrize("name", WINDOW_DETECTORS)
def test_unfitted_detector_refuses_to_score_or_save(name, tmp_path):
    det = REGISTRY[name].make(OPTIONS.get(name))
    assert not det.is_fitted
    with pytest.raises(NotFittedError):
        det.score(windows())
    with pytest.raises(NotFittedError):
        det.save(tmp_path / f"{name}{REGISTRY[name].suffix}")


@pytest.mark.parametrize("name", WINDOW_DETECTORS)
def test_fit_score_save_load_round_trip(name, tmp_path):
    spec = REGISTRY[name]
    det = fitted(name)
    config = dataclasses.replace(det.config)
    assert isinstance(det, spec.cls) and det.is_fitted
    scores = det.score(windows())
    assert scores.shape == (len(windows()),) and np.issubdtype(scores.dtype, np.floating)
    assert np.isfinite(scores).all(), f"{name}: non-finite scores"
    assert det.config == config, "fit changed the configuration"
    # the same data and configuration give the same detector
    np.testing.assert_array_equal(fitted(name).score(windows()), scores)
    path = det.save(tmp_path / f"{name}{spec.suffix}")
    back = spec.load(path)
    assert type(back) is spec.cls and back.is_fitted and back.config == det.config
    np.testing.assert_array_equal(back.score(windows()), scores)
    # a saved model names its type: another detector refuses it
    other = next(n for n in WINDOW_DETECTORS if REGISTRY[n].suffix == spec.suffix and n != name)
    with pytest.raises(ValueError, match="expected a"):
        REGISTRY[other].load(path)


def chunk_session(seed: int, chunks: int = 6) -> ChunkPoints:
    """Chunk means on a line e1 = -2e-4 d + 1e-3 (rad) with a little noise."""
    rng = np.random.default_rng(seed)
    d = np.linspace(0.0, 1.0, chunks) + rng.normal(0, 0.05, chunks)
    return ChunkPoints(np.arange(chunks) * 3600.0, -2e-4 * d + 1e-3 + rng.normal(0, 2e-6, chunks), d, session=seed)


@pytest.mark.parametrize("name", SESSION_DETECTORS)
def test_session_detector_contract(name):
    spec = REGISTRY[name]
    det = spec.make()
    with pytest.raises(NotFittedError):
        det.statistic(chunk_session(0))
    assert det.fit(chunk_session(0)) is det and det.is_fitted
    stat = det.statistic(chunk_session(0))
    assert isinstance(stat, float) and np.isfinite(stat)
    assert isinstance(det.alarm(chunk_session(0)), bool)
    assert spec.make().fit(chunk_session(0)).statistic(chunk_session(0)) == stat
    with pytest.raises(ValueError, match="session-scale"):
        spec.fit(None, windows())


def test_every_named_group_is_of_registered_window_detectors():
    from detectors import names

    groups = {k: v for k, v in vars(names).items() if k.endswith("_DETECTORS")}
    assert groups
    for name, group in groups.items():
        kind = ROW_DETECTORS if name == "FULL_RATE_DETECTORS" else WINDOW_DETECTORS
        assert set(group) <= set(kind) and len(set(group)) == len(group), name
