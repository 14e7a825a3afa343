"""The predictive detector (detectors.predictive): a clean-trained, frozen LSTM regression head whose
forecast of the tip displacement over a window's last 20 frames is scored against the realised one."""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest

from detectors.evaluation import auc
from detectors.predictive import PREFIX, Predictive, realised_displacement
from detectors.registry import spec
from detectors.windows import HORIZON, WINDOW, WindowSet, concat, draw_onset, make_windows
from twin.commands import sweep
from twin.commands import teleop_fold as teleop  # the motion these residual bounds were set on (the old generator)
from twin.injection import Injection
from twin.kinematics import tip_position
from twin.telemetry import Telemetry, resample_hold
from twin.transmission import LOG_SLOT
from twin.trial import run_trials

RATE = 100.0  #: rows/s of the logs here (the twin's own rate)
OPTIONS = {"hidden": 16, "max_epochs": 25, "patience": 5, "seed": 3}


@functools.cache
def clean_log(kind: str, seed: int) -> Telemetry:
    gen = {"teleop": teleop, "sweep": sweep}[kind]
    return resample_hold(run_trials(gen(30.0, seed=seed), [None], threads=2)[0].clean, RATE, origin=0.0)


@functools.cache
def train_val() -> tuple[WindowSet, WindowSet]:
    train = concat([make_windows(clean_log(k, s), f"{k}{s}") for k, s in (("teleop", 1), ("sweep", 2), ("teleop", 4))])
    return train, make_windows(clean_log("sweep", 5), "val", stride=15)


@functools.cache
def fitted() -> Predictive:
    train, val = train_val()
    return Predictive(**OPTIONS).fit(train, val)


def test_prefix_and_realised_displacement_are_the_window_s_own():
    assert PREFIX + HORIZON == WINDOW and spec("predictive").fits_on == "clean" and spec("predictive").stops_early
    w = make_windows(clean_log("teleop", 1), "s").take(slice(0, 5))
    q = w.x[:, :, list(LOG_SLOT)].astype(float)
    np.testing.assert_allclose(realised_displacement(w), tip_position(q[:, -1]) - tip_position(q[:, PREFIX - 1]))


def test_the_forecast_residual_of_clean_windows_is_below_that_of_the_same_windows_with_a_c_step():
    det = fitted()
    tel = clean_log("teleop", 7)  # a held-out session
    starts = np.arange(10, len(tel.time[::5]) - WINDOW + 1, WINDOW)
    clean = make_windows(tel, "test", starts=starts)
    rng = np.random.default_rng(2)
    stepped = []
    for s in starts.tolist():
        inj = Injection("C", "step", 0, math.radians(10.0), draw_onset(int(s), rng, RATE))
        stepped.append(make_windows(inj.edit_log(tel), "test", starts=np.array([s])))
    attacked = concat(stepped)
    # the step lies after the forecast's prefix: its input is the clean one, the realised motion is not
    np.testing.assert_array_equal(attacked.x[:, :PREFIX], clean.x[:, :PREFIX])
    np.testing.assert_array_equal(det.forecast(attacked), det.forecast(clean))
    s_clean, s_att = det.score(clean), det.score(attacked)
    # window by window (the same windows), and pooled: a forecast over 1 s of motion (20 frames at
    # 100 rows/s) misses clean motion by ~10 mm, so only a step of that size at the tip shows
    assert np.mean(s_att > s_clean) > 0.8
    assert np.median(s_att) > 1.5 * np.median(s_clean) and auc(s_att, s_clean) > 0.65


def test_clean_trained_frozen_and_deterministic(tmp_path):
    train, val = train_val()
    det = fitted()
    # injected training windows are not used: the same fit with them added is the same network
    att = replace(train.take(slice(0, 20)), label=np.ones(20, np.int64))
    att = replace(att, x=att.x + np.float32(0.1))
    with_injected = Predictive(**OPTIONS).fit(concat([train, att]), val)
    w = train_val()[1]
    np.testing.assert_array_equal(with_injected.score(w), det.score(w))
    again = Predictive(**OPTIONS).fit(train, val)
    np.testing.assert_array_equal(again.score(w), det.score(w))
    loaded = Predictive.load(det.save(tmp_path / "p.pt"))
    np.testing.assert_array_equal(loaded.score(w), det.score(w))
    assert det.score(w).shape == (len(w),) and np.all(det.score(w) >= 0)
    assert len(det.val_history_) == det.epochs_ and 1 <= det.best_epoch_ <= det.epochs_


def test_bad_input_is_a_clear_error():
    train, _ = train_val()
    with pytest.raises(ValueError, match="at least 2 clean"):
        Predictive().fit(replace(train, label=np.ones(len(train), np.int64)))
    bad = replace(train.take(slice(0, 4)), x=train.x[:4].copy())
    bad.x[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match="window 1"):
        fitted().score(bad)
    with pytest.raises(ValueError, match="hidden"):
        Predictive(hidden=0)
