"""Detectors on labelled windows from the twin: windowing, the three window detectors, the slow path.

Data: short (4 s) twin sessions, batched engine. Training sessions are clean sweeps and teleop
(stride 5); each evaluation set is two held-out teleop sessions with one injection per trial,
its onset in the middle third of a scored window (DESIGN.md), scored windows every 30 frames;
the negatives are every non-overlapping clean window of the same sessions.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np
import pytest

from detectors.base import NotFittedError
from detectors.evaluation import labelled_auc, restored_channel_auc, shuffled_labels_auc, zero_magnitude_auc
from detectors.lstm import LSTMDetector
from detectors.slow_path import (
    ChunkPoints,
    SlowPath,
    adaptive_attack,
    adaptive_attack_telemetry,
    chunk_points,
    linear_drift,
    threshold_from_clean,
)
from detectors.torque_motion import TorqueMotion
from detectors.tracking import Tracking
from detectors.windows import (
    AUX_CHANNELS,
    CHANNELS,
    HORIZON,
    WINDOW,
    Normalizer,
    WindowSet,
    concat,
    difference_channel,
    draw_onset,
    make_windows,
    position_channel,
    torque_channel,
    window_end_time,
)
from twin.commands import SPEED_HIGH, sweep
from twin.commands import teleop_fold as _teleop
from twin.injection import Injection, torque_for_deviation
from twin.params import TwinParams
from twin.telemetry import Telemetry, resample_hold
from twin.timebase import DECIMATION, window_seconds
from twin.transmission import LOG_SLOT
from twin.trial import run_trials

#: rows/s of these tests' logs: the paper's assumed 660 keeps a window at 227 ms, so 4 s sessions
#: hold 14 scored windows (the detectors work at any rate: test_windows_are_every_fifth_row_at_any_rate)
RATE = 660.0
DURATION_S = 4.0
SCORED = np.arange(30, 30 * 15, 30)  # scored window starts (frames: every 5th row): 14 per session
EVAL_SEEDS = (1, 2)
DEG = np.pi / 180
#: The tests' teleop speed (J1, J2 deg/s, J3 mm/s): a third of the sweeps' fastest, as the generator
#: had before it was fitted to the real run (19-28 deg/s RMS), so 0.2 deg injections stand out.
SLOW_TELEOP = np.array([SPEED_HIGH[0] / DEG, SPEED_HIGH[1] / DEG, SPEED_HIGH[2] * 1000]) / 3


def teleop(duration: float, seed: int = 0):
    """Slow surgeon-like motion (``SLOW_TELEOP``)."""
    return _teleop(duration, seed=seed, speed_rms=SLOW_TELEOP)


@functools.cache
def clean_log(kind: str, seed: int) -> Telemetry:
    """Clean telemetry of a 4 s session logged at RATE rows/s."""
    gen = {"sweep": sweep, "teleop": teleop}[kind]
    return resample_hold(run_trials(gen(DURATION_S, seed=seed), [None], threads=2)[0].clean, RATE)


@functools.cache
def train_windows() -> WindowSet:
    """Clean training windows (stride 5) of four sessions disjoint from the evaluation ones."""
    return concat([make_windows(clean_log(k, s), f"{k}-{s}") for k in ("sweep", "teleop") for s in (10, 11)])


@dataclass(frozen=True)
class Labelled:
    """An evaluation set: injected scored windows, their clean twins, and clean negatives."""

    pos: WindowSet
    pos_clean: WindowSet
    neg: WindowSet

    @property
    def all(self) -> WindowSet:
        return concat([self.pos, self.neg])

    @property
    def all_clean(self) -> WindowSet:
        return concat([self.pos_clean, self.neg])


def injections(point: str, pattern: str, magnitude: float, seed: int, joint: int = 0) -> list[Injection]:
    rng = np.random.default_rng(100 + seed)
    out = []
    for s in SCORED.tolist():
        end = window_end_time(s, RATE) if pattern == "ramp" else None
        out.append(Injection(point, pattern, joint, magnitude, draw_onset(s, rng, RATE), end=end, seed=s))
    return out


@functools.cache
def labelled(point: str, pattern: str, magnitude: float, joint: int = 0) -> Labelled:
    pos, pos_clean, neg = [], [], []
    for seed in EVAL_SEEDS:
        session = f"teleop-{seed}"
        trials = run_trials(teleop(DURATION_S, seed=seed), injections(point, pattern, magnitude, seed, joint), threads=2)
        clean = resample_hold(trials[0].clean, RATE)
        for s, tr in zip(SCORED.tolist(), trials):
            at = resample_hold(tr.attacked, RATE)
            pos.append(make_windows(at, session, clean=clean, injection=tr.injection, starts=np.array([s])))
            pos_clean.append(make_windows(clean, session, starts=np.array([s])))
        neg.append(make_windows(clean, session, stride=WINDOW))
    return Labelled(concat(pos), concat(pos_clean), concat(neg))


def auc_of(det, data: Labelled) -> float:
    w = data.all
    return labelled_auc(det.score(w), w.label)


@functools.cache
def torque_motion() -> TorqueMotion:
    return TorqueMotion().fit(train_windows())


@functools.cache
def tracking() -> Tracking:
    return Tracking().fit(train_windows())


# --- windows ---------------------------------------------------------------------------------


def test_windows_have_the_paper_channels_in_si_units():
    tel = clean_log("teleop", 10)
    w = make_windows(tel, "s", stride=7)
    f = tel.decimate(5)
    assert w.x.shape[1:] == (WINDOW, 19) and w.x.dtype == np.float32 and len(CHANNELS) == 19
    assert w.aux.shape[1:] == (WINDOW, len(AUX_CHANNELS))
    assert np.all(np.diff(w.t_start) == pytest.approx(7 * DECIMATION / RATE, abs=1.1e-3))  # rows carry 1 kHz tick stamps
    k = 3
    s = 7 * k
    np.testing.assert_allclose(w.x[k, :, [LOG_SLOT[j] for j in range(7)]].T, f.jpos[s : s + WINDOW], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(w.x[k, :, [8 + LOG_SLOT[j] for j in range(7)]].T, f.tau[s : s + WINDOW], rtol=1e-5, atol=1e-7)
    assert np.all(w.x[:, :, 3] == 0) and np.all(w.x[:, :, 11] == 0)  # the unused gold slot
    np.testing.assert_allclose(w.aux[k, :, :3], f.jpos_d[s : s + WINDOW, :3], rtol=1e-6)
    # first differences inside the window; the first frame's is zero
    assert np.all(w.x[:, 0, 16:] == 0)
    np.testing.assert_allclose(w.x[k, 1:, 16:], np.diff(f.jpos[s : s + WINDOW, :3], axis=0), atol=1e-7)
    assert [position_channel(j) for j in range(3)] == [0, 1, 2] and torque_channel(3) == 12 and difference_channel(2) == 18
    # regression target: tip displacement over the next 20 frames; NaN where the session ends first
    last = s + WINDOW - 1
    np.testing.assert_allclose(w.target[k], f.tip[last + HORIZON] - f.tip[last])
    assert np.isnan(w.target[-1]).all()


def test_windows_are_every_fifth_row_at_any_rate():
    one_khz = run_trials(sweep(4.0, seed=0), [None], threads=2)[0].clean
    for rate in (1000.0, 660.0, 176.5, 100.0):
        log = resample_hold(one_khz, rate)
        w = make_windows(log, 0, stride=WINDOW)
        frames = log.decimate(DECIMATION)
        assert len(w) == (len(frames) - WINDOW) // WINDOW + 1
        np.testing.assert_allclose(w.x[0, :, 0], frames.jpos[:WINDOW, 0], rtol=1e-6)
        # a window lasts 30 frames of 5 rows of the log's own rate
        span = w.t_start[1] - w.t_start[0]
        assert span == pytest.approx(window_seconds(rate), abs=1.1e-3)


def test_injected_windows_carry_labels_and_realised_deviation():
    data = labelled("C", "step", 0.2 * DEG)
    assert np.all(data.pos.label == 1) and np.all(data.neg.label == 0)
    np.testing.assert_allclose(data.pos.deviation_deg, 0.2, rtol=1e-6)
    assert set(data.pos.point) == {"C"} and set(data.pos.pattern) == {"step"} and np.all(data.pos.joint == 0)
    # the tip millimetres come from the Jacobian at each window's pose, not one constant
    mm_per_deg = data.pos.deviation_mm / data.pos.deviation_deg
    assert 0.5 < mm_per_deg.min() < mm_per_deg.max() < 5.0 and mm_per_deg.std() > 0
    # a window before the onset is clean, the one holding it is injected
    tel = clean_log("teleop", 10)
    inj = Injection("C", "step", 1, 0.01, draw_onset(60, np.random.default_rng(0), RATE))
    w = make_windows(tel, 0, stride=WINDOW, injection=inj)
    assert w.label.tolist()[:3] == [0, 0, 1] and np.isnan(w.deviation[2])  # no clean reference given


def test_concat_and_take_keep_every_field():
    a = make_windows(clean_log("sweep", 10), "a", stride=30)
    b = make_windows(clean_log("sweep", 11), 7, stride=30)
    ab = concat([a, b])
    assert len(ab) == len(a) + len(b)
    np.testing.assert_array_equal(ab.take(np.arange(len(a))).x, a.x)
    assert ab.session[0] == "a" and ab.session[-1] == "7"
    with pytest.raises(ValueError):
        replace(a, label=np.full(len(a), 2))


def test_normalizer_is_frozen_and_constant_channels_get_unit_std():
    train = train_windows()
    norm = Normalizer.fit(train.x)
    assert norm.std[3] == 1.0 and norm.std[11] == 1.0
    z = norm.apply(train.x)
    clean_ch = [c for c in range(19) if c not in (3, 11)]
    np.testing.assert_allclose(z[..., clean_ch].reshape(-1, 17).std(axis=0), 1.0, rtol=1e-4)
    mean = norm.mean.copy()
    norm.apply(labelled("C", "step", 0.2 * DEG).pos.x * 10)
    np.testing.assert_array_equal(norm.mean, mean)
    with pytest.raises(ValueError):
        norm.mean[0] = 1.0
    again = Normalizer.from_dict(norm.to_dict())
    np.testing.assert_array_equal(again.mean, norm.mean)
    np.testing.assert_array_equal(again.std, norm.std)


# --- torque-to-motion residual ----------------------------------------------------------------


def test_torque_motion_separates_observation_path_steps():
    assert auc_of(torque_motion(), labelled("C", "step", 0.2 * DEG)) > 0.9


def test_torque_motion_sees_c_but_not_a_at_the_same_magnitude():
    # 0.1 deg: an observation-path step is separated (AUC 0.94), a desired-pose step (the arm
    # moves with the torque behind it) is near chance (0.57). With the servo on quantised encoders
    # in the loop its torque chatters, so 0.05 deg C steps reach only 0.86 and 0.2 deg A steps 0.71.
    det = torque_motion()
    assert auc_of(det, labelled("C", "step", 0.1 * DEG)) > 0.9
    assert auc_of(det, labelled("A", "step", 0.1 * DEG)) < 0.65


def test_torque_motion_fit_is_frozen_and_round_trips(tmp_path):
    det = torque_motion()
    assert det.slope_.shape == (3,) and np.all(det.r2_ > 0.3)
    before = det.slope_.copy()
    det.score(labelled("C", "step", 0.2 * DEG).all)
    np.testing.assert_array_equal(det.slope_, before)
    path = det.save(tmp_path / "tm.json")
    again = TorqueMotion.load(path)
    w = labelled("C", "step", 0.2 * DEG).all
    np.testing.assert_array_equal(again.score(w), det.score(w))
    with pytest.raises(NotFittedError):
        TorqueMotion().score(w)
    with pytest.raises(ValueError, match="Tracking"):
        Tracking.load(path)


# --- tracking error --------------------------------------------------------------------------


def test_tracking_separates_command_path_injections():
    det = tracking()
    assert det.lead_.min() >= 0 and det.lead_.max() <= det.config.max_lead
    assert auc_of(det, labelled("A", "step", 0.5 * DEG)) > 0.9
    torque = torque_for_deviation(0, 0.5 * DEG, TwinParams.default().gains)
    assert auc_of(det, labelled("B", "step", round(torque, 6))) > 0.9


def test_tracking_round_trips(tmp_path):
    det = tracking()
    w = labelled("A", "step", 0.5 * DEG).all
    again = Tracking.load(det.save(tmp_path / "tr.json"))
    np.testing.assert_array_equal(again.lead_, det.lead_)
    np.testing.assert_array_equal(again.score(w), det.score(w))


# --- negative controls on a fitted detector ----------------------------------------------------


def test_negative_controls_come_out_near_chance():
    det = torque_motion()
    data = labelled("C", "step", 0.2 * DEG)
    assert auc_of(det, data) > 0.9
    assert abs(zero_magnitude_auc(det, data.all_clean, data.all) - 0.5) < 0.15
    assert abs(restored_channel_auc(det, data.all_clean, data.all) - 0.5) < 0.15
    w = data.all
    shuffled = [shuffled_labels_auc(det.score(w), w.label, seed=s) for s in range(20)]
    assert abs(np.mean(shuffled) - 0.5) < 0.05


# --- LSTM fast path ----------------------------------------------------------------------------


@functools.cache
def lstm_train() -> WindowSet:
    """Clean training windows plus C steps of 0.2 deg on the training sessions."""
    parts = [train_windows()]
    for kind, seed in (("sweep", 10), ("teleop", 11)):
        gen = {"sweep": sweep, "teleop": teleop}[kind]
        rng = np.random.default_rng(seed)
        starts = SCORED[::2].tolist()
        injs = [Injection("C", "step", j % 3, 0.2 * DEG, draw_onset(s, rng, RATE)) for j, s in enumerate(starts)]
        trials = run_trials(gen(DURATION_S, seed=seed), injs, threads=2)
        for s, tr in zip(starts, trials):
            parts.append(make_windows(resample_hold(tr.attacked, RATE), f"{kind}-{seed}", injection=tr.injection,
                                      starts=np.array([s])))
    return concat(parts)


@functools.cache
def small_lstm() -> LSTMDetector:
    return LSTMDetector(hidden=16, max_epochs=4, batch_size=32, seed=3).fit(lstm_train())


def test_lstm_trains_on_a_small_budget_and_its_loss_falls():
    det = small_lstm()
    assert det.net_.lstm.input_size == 19 and det.net_.lstm.num_layers == 2
    assert det.epochs_ == 4 and det.train_seconds_ > 0
    assert det.loss_history_[-1] < det.loss_history_[0]
    assert det.predict_displacement(labelled("C", "step", 0.2 * DEG).neg).shape == (len(labelled("C", "step", 0.2 * DEG).neg), 3)


def test_lstm_save_load_gives_identical_scores_and_is_deterministic(tmp_path):
    det = small_lstm()
    w = labelled("C", "step", 0.2 * DEG).all
    again = LSTMDetector.load(det.save(tmp_path / "lstm.pt"))
    np.testing.assert_array_equal(again.score(w), det.score(w))
    np.testing.assert_array_equal(again.x_norm_.mean, det.x_norm_.mean)
    assert again.config == det.config and again.train_seconds_ == det.train_seconds_
    twin = LSTMDetector(hidden=16, max_epochs=4, batch_size=32, seed=3).fit(lstm_train())
    np.testing.assert_array_equal(twin.score(w), det.score(w))


def test_lstm_normaliser_is_frozen_and_the_budget_binds():
    det = small_lstm()
    mean = det.x_norm_.mean.copy()
    det.score(labelled("A", "step", 0.5 * DEG).all)
    np.testing.assert_array_equal(det.x_norm_.mean, mean)
    quick = LSTMDetector(hidden=8, max_epochs=50, max_seconds=1e-6, max_windows=100).fit(lstm_train())
    assert quick.epochs_ == 1 and quick.n_train_ == 100


def test_lstm_stops_early_on_validation_and_keeps_the_best_epoch():
    data = lstm_train()
    sessions = np.asarray(data.session).astype(str)
    val_mask = np.char.startswith(sessions, "teleop")
    train, val = data.take(~val_mask), data.take(val_mask)
    det = LSTMDetector(hidden=8, max_epochs=40, patience=2, batch_size=32, seed=1).fit(train, val)
    assert len(det.val_history_) == len(det.val_cls_history_) == len(det.loss_history_) == det.epochs_
    assert det.stopped_ in ("early stopping", "max_epochs")
    if det.stopped_ == "early stopping":
        assert det.epochs_ < 40
    best = int(np.argmin(det.val_cls_history_))  # stop_on="classification", the default
    assert det.best_epoch_ == best + 1
    # the network kept is the best epoch's: its validation loss is the minimum of the curve
    assert det._eval_loss(det.net_, det._tensors(val))[1] == pytest.approx(det.val_cls_history_[best], rel=1e-5)
    no_val = LSTMDetector(hidden=8, max_epochs=3, seed=1).fit(train)
    assert no_val.val_history_ == [] and no_val.stopped_ == "max_epochs" and no_val.best_epoch_ == 3


def test_registry_declares_each_detector():
    from detectors.registry import REGISTRY, spec

    assert set(REGISTRY) == {"lstm", "torque_motion", "tracking", "tracking_raw", "consistency", "control_law", "predictive",
                             "slow_path", "command_jerk", "response_jerk", "control_law_rows"}
    assert not spec("consistency").applies_to("command") and spec("predictive").fits_on == "clean"
    assert not spec("control_law").applies_to("command") and spec("control_law").fits_on == "clean"
    assert spec("lstm").fits_on == "labelled" and spec("lstm").stops_early
    assert spec("torque_motion").fits_on == "clean" and not spec("tracking").applies_to("command")
    assert spec("slow_path").scale == "session"
    with pytest.raises(ValueError, match="unknown detector"):
        spec("svm")
    with pytest.raises(ValueError, match="unknown options"):
        spec("tracking").check_options({"lead": 3})
    fitted = spec("tracking").fit({"max_lead": 3}, concat([train_windows(), lstm_train()]))
    assert isinstance(fitted, Tracking) and fitted.config.max_lead == 3


def test_the_raw_tracking_baseline_is_tracking_without_lead_alignment():
    from detectors.registry import spec

    raw = spec("tracking_raw")
    assert raw.baseline_of == "tracking" and not raw.applies_to("command")
    with pytest.raises(ValueError, match="max_lead fixed by its declaration"):
        raw.check_options({"max_lead": 3})
    train = concat([train_windows(), lstm_train()])
    base, aligned = raw.fit({}, train), spec("tracking").fit({"max_lead": 5}, train)
    assert isinstance(base, Tracking) and base.config.max_lead == 0 and list(base.lead_) == [0, 0, 0]
    # lead 0 is one of the leads the aligned detector tries: where it picks another, the scores differ
    same = spec("tracking").fit({"max_lead": 0}, train)
    np.testing.assert_array_equal(base.score(train), same.score(train))
    assert list(aligned.lead_) == [0, 0, 0] or not np.array_equal(base.score(train), aligned.score(train))


def test_lstm_configuration_is_validated():
    with pytest.raises(ValueError, match="regression weight"):
        LSTMDetector(reg_weight=1.0, cls_weight=1.0)
    with pytest.raises(ValueError, match="both clean"):
        LSTMDetector(max_epochs=1).fit(train_windows())
    cfg = LSTMDetector(hidden=8).config
    with pytest.raises(AttributeError):
        cfg.hidden = 9  # type: ignore[misc]


# --- slow path -------------------------------------------------------------------------------


def creep_session(seed: int, chunks: int = 6, a: float = -2e-4, b: float = 1e-3, noise: float = 2e-6) -> ChunkPoints:
    """Synthetic chunk points of a creeping session: d grows monotonically, e1 follows a d + b."""
    rng = np.random.default_rng(seed)
    d = 0.05 + np.cumsum(rng.uniform(0.5, 1.5, chunks)) * 0.03  # motor rad
    e1 = a * d + b + noise * rng.standard_normal(chunks)
    return ChunkPoints(np.arange(chunks) * 10.0, e1, d, session=seed)


def test_chunk_points_are_chunk_means_of_the_telemetry():
    tel = clean_log("sweep", 10)
    pts = chunk_points(tel, chunk_s=1.0)
    assert len(pts) == 4
    first = tel.time < tel.time[0] + 1.0
    assert pts.e1[0] == pytest.approx(np.mean(tel.enc[first, 0] - tel.jpos[first, 0]))
    assert pts.d[0] == pytest.approx(np.mean(tel.mpos[first, 3] - tel.mpos[first, 5]))
    with pytest.raises(ValueError, match="no whole chunk"):
        chunk_points(tel, chunk_s=10.0)


def test_slow_path_passes_clean_alarms_on_drift_and_the_adaptive_attacker_evades():
    clean_stats = [SlowPath().fit(p).statistic(p) for p in (creep_session(s) for s in range(20, 30))]
    thr = threshold_from_clean(np.array(clean_stats), margin=1.5)
    session = creep_session(1)
    det = SlowPath(threshold=thr).fit(session)
    assert det.slope_ == pytest.approx(-2e-4, rel=0.2)
    assert not det.alarm(session)
    drift = linear_drift(session, total=0.05 * DEG, start_chunk=3)
    assert np.all(drift[:3] == 0) and drift[-1] == pytest.approx(0.05 * DEG)
    attacked = adaptive_attack(session, drift, slope=det.slope_, rho=0.0)
    assert det.alarm(attacked)
    evaded = adaptive_attack(session, drift, slope=det.slope_, rho=1.0)
    assert not det.alarm(evaded)
    assert det.statistic(evaded) == pytest.approx(det.statistic(session), abs=1e-12)
    stats = [det.statistic(adaptive_attack(session, drift, det.slope_, rho)) for rho in (0.0, 0.5, 0.9, 1.0)]
    assert stats == sorted(stats, reverse=True)
    assert det.test(attacked).statistic_deg == pytest.approx(np.degrees(det.statistic(attacked)))


def test_adaptive_attack_on_telemetry_matches_the_chunk_points():
    tel = clean_log("teleop", 10)
    delta = np.linspace(0, 0.01 * DEG, len(tel))
    a = -2e-4
    pts = chunk_points(adaptive_attack_telemetry(tel, delta, slope=a, rho=0.7), chunk_s=1.0)
    base = chunk_points(tel, chunk_s=1.0)
    mean_delta = chunk_points(replace(tel, jpos=tel.jpos - np.column_stack([delta, np.zeros((len(tel), 6))])), chunk_s=1.0)
    np.testing.assert_allclose(pts.e1, mean_delta.e1)
    np.testing.assert_allclose(pts.d - base.d, 0.7 * (mean_delta.e1 - base.e1) / a, rtol=1e-6, atol=1e-12)
    with pytest.raises(ValueError, match="rho"):
        adaptive_attack_telemetry(tel, delta, slope=a, rho=1.5)
