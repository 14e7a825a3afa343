"""Negative controls in the campaign's own test layout (docs/controls.md).

The campaign's test split gives every session the same share of positives (each session's hosts
carry one injected window per block, configuration and magnitude). Here:

1. with synthetic scores in that layout, the within-session label shuffle has AUC 0.5 whatever
   the scores (a strong detector with session offsets; scores that are the labels themselves), so
   it cannot fail, while the zero-magnitude control (the hosts' own clean windows against the
   negatives) fails on a position shortcut and the alternating layout (sessions.split_windows)
   removes it;
2. through the campaign's own code path (run_campaign on a small configuration), an artefact
   planted only inside the separately simulated pieces (their reported positions carrying a noise
   the session's own log lacks, as a continuation seeded differently would) fails the
   zero-magnitude control of both detectors run, pooled and in every cell, while the same campaign
   without it passes.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest

import experiments.campaign.sessions as sessions_mod
from detectors.evaluation import bootstrap_auc_ci, control_verdict, equal_shares, labelled_auc, shuffle_within_sessions
from experiments.campaign import CampaignConfig, run_campaign
from experiments.campaign.sessions import flipped, split_windows, twin_sessions

# --- 1. synthetic scores in the campaign's equal-share layout ---------------------------------

#: floors_full.json's test layout: 12 sessions of 20 negatives and 1,800 injected windows each.
N_SESSIONS, N_NEG, N_POS = 12, 20, 1800


def equal_share_layout(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(scores, labels, sessions) of a strong detector (positives 2 sd up) whose scores carry a
    session offset (sd 3) in the campaign's equal-share test layout."""
    rng = np.random.default_rng(seed)
    sessions = np.repeat(np.arange(N_SESSIONS), N_NEG + N_POS)
    labels = np.tile(np.r_[np.zeros(N_NEG, int), np.ones(N_POS, int)], N_SESSIONS)
    offset = rng.normal(0, 3, N_SESSIONS)[sessions]
    return offset + 2.0 * labels + rng.normal(0, 1, len(labels)), labels, sessions


def test_within_session_shuffle_cannot_fail_with_equal_shares():
    scores, labels, sessions = equal_share_layout(0)
    assert equal_shares(labels, sessions)
    assert labelled_auc(scores, labels) > 0.6  # the detector itself separates the classes
    shuffled = [labelled_auc(scores, shuffle_within_sessions(labels, sessions, s)) for s in range(200)]
    # the figure: 0.500 +- 0.012 for a strong detector with session offsets
    assert abs(np.mean(shuffled) - 0.5) < 0.005 and 0.005 < np.std(shuffled) < 0.02
    # even scores that ARE the labels: every session's share is kept, so the shuffle sits at chance
    perfect = [labelled_auc(labels.astype(float), shuffle_within_sessions(labels, sessions, s)) for s in range(50)]
    assert abs(np.mean(perfect) - 0.5) < 0.01
    # with unequal shares the same shuffle of the same scores is far from chance: it can fail there
    share = np.where(np.arange(N_SESSIONS) % 2 == 1, 0.6, 0.1)
    rng = np.random.default_rng(1)
    uneq = (rng.random(len(labels)) < share[sessions]).astype(int)
    assert not equal_shares(uneq, sessions)
    got = labelled_auc(scores + 3.0 * (np.arange(N_SESSIONS) % 2 == 1)[sessions],
                       shuffle_within_sessions(uneq, sessions, 0))
    assert got > 0.6  # a session feature aligned with the shares: the shuffle fails, as it must


def position_layout(alternate: bool, trend: float = 1.0, n_windows: int = 6, per_host: int = 40, seed: int = 0
                    ) -> dict[str, np.ndarray]:
    """The quick preset's test layout (12 sessions of ``n_windows`` scored windows, every other one
    a negative, ``per_host`` injected windows per host) with clean scores that fall by ``trend``
    per window (a start-up transient, a phase of the motion): zero-magnitude positives are the
    hosts' own clean windows, bit for bit (as the campaign's pieces are)."""
    rng = np.random.default_rng(seed)
    pos, neg, ps, ns = [], [], [], []
    for s in range(12):
        starts = np.arange(n_windows)
        negatives, hosts = split_windows("test", starts, alternate and s % 2 == 1)
        score = -trend * starts + rng.normal(0, 1, n_windows)
        neg.append(score[negatives])
        ns.append(np.full(len(negatives), s))
        pos.append(np.repeat(score[hosts], per_host))
        ps.append(np.full(len(hosts) * per_host, s))
    return {k: np.concatenate(v) for k, v in (("pos", pos), ("neg", neg), ("pos_s", ps), ("neg_s", ns))}


def zero_magnitude_verdict(d: dict[str, np.ndarray], attacked_auc: float = 0.95) -> tuple[float, dict]:
    from detectors.evaluation import auc

    ci = bootstrap_auc_ci(d["pos"], d["pos_s"], d["neg"], d["neg_s"], n_boot=400, seed=0)
    return auc(d["pos"], d["neg"]), control_verdict(ci, attacked_auc)


def test_zero_magnitude_control_fails_on_a_position_shortcut_and_the_alternating_layout_removes_it():
    # fixed roles (the layout before issue 23): every session's negatives sit at the same positions
    fixed = position_layout(alternate=False)
    a, v = zero_magnitude_verdict(fixed)
    assert a < 0.45 and v["verdict"] == "fail"
    # its within-session shuffle cannot see it: equal shares, AUC 0.5 whatever the scores
    scores = np.r_[fixed["neg"], fixed["pos"]]
    labels = np.r_[np.zeros(len(fixed["neg"]), int), np.ones(len(fixed["pos"]), int)]
    sess = np.r_[fixed["neg_s"], fixed["pos_s"]]
    assert equal_shares(labels, sess)
    assert abs(np.mean([labelled_auc(scores, shuffle_within_sessions(labels, sess, k)) for k in range(50)]) - 0.5) < 0.02
    # alternating roles (split_windows with the session index): the same trend no longer tilts it
    a, v = zero_magnitude_verdict(position_layout(alternate=True))
    assert abs(a - 0.5) < 0.1 and v["holds_chance"] and v["verdict"] == "pass"


def test_split_windows_alternates_the_roles_and_keeps_them_disjoint():
    starts = np.arange(10, 200, 30)
    for n in (6, 7):
        for flip in (False, True):
            neg, hosts = split_windows("test", starts[:n], flip)
            assert not set(neg.tolist()) & set(hosts.tolist()) and len(neg) == n // 2 and neg[0] == starts[int(flip)]
            assert set(neg.tolist()) | set(hosts.tolist()) <= set(starts[:n].tolist())
    np.testing.assert_array_equal(split_windows("train", starts, True)[1], starts)
    # twin sessions: each generator x load condition's successive test sessions alternate, and
    # each generator has as many sessions of either kind (the quick preset: 3 per condition)
    for cfg in (CampaignConfig.quick(), LAYOUT):
        specs = [s for s in twin_sessions(cfg) if s.split == "test"]
        by_condition: dict[tuple[str, str], list[bool]] = {}
        for spec in specs:
            by_condition.setdefault((spec.generator, spec.load), []).append(flipped(cfg, spec))
        assert all(all(a != b for a, b in itertools.pairwise(v)) for v in by_condition.values()), by_condition
        for gen in cfg.generators:
            got = [f for (g, _), v in by_condition.items() if g == gen for f in v]
            assert sum(got) * 2 == len(got), (gen, by_condition)


# --- 2. a planted shortcut through the campaign's code path -------------------------------------

#: A small campaign: 660 rows/s (short windows), 3 s sessions, C and A steps at 0.1-1 deg, the two
#: cheapest detectors, no clean hours, no learning curve.
LAYOUT = CampaignConfig(
    name="layout", log_rate_hz=660.0, train_seeds=(1, 2, 3, 4), validation_seeds=(5,), test_seeds=tuple(range(6, 18)),
    duration_s=3.0, magnitude_min_deg=0.1, magnitude_max_deg=1.0, n_magnitudes=3, points=("A", "C"), patterns=("step",),
    positives_per_session=2, streams=("observation",), detectors=("torque_motion", "consistency"), n_boot=200,
    learning_curve=(), calibration_hours=0.0, measurement_hours=0.0)
#: The planted pieces' reported-position noise, rad RMS (0.0057 deg: about twice the consistency
#: check's quick C floor, far below the other detectors').
PIECE_NOISE_RAD = 1e-4


def _noisy_position_rows(original):
    """``sessions._rows_of`` (which only the separately simulated pieces go through) with the
    piece's reported joint positions carrying a noise the session's own log lacks, drawn from the
    piece's own stream (as a continuation seeded differently would): an artefact inside the pieces
    only, the same in an injected window and in its clean twin."""
    def rows_of(tel, first_row: int, n_rows: int, rate: float):
        rng = np.random.default_rng(first_row)
        noisy = tel.jpos + PIECE_NOISE_RAD * rng.standard_normal(tel.jpos.shape)
        return original(dataclasses.replace(tel, jpos=noisy), first_row, n_rows, rate)
    return rows_of


@pytest.fixture(scope="module")
def layout_runs(tmp_path_factory) -> dict[str, dict]:
    out: dict[str, dict] = {}
    root = Path(tmp_path_factory.mktemp("layout"))
    out["clean"] = run_campaign(LAYOUT, root / "clean").results.controls
    with pytest.MonkeyPatch.context() as mp:  # only the pieces go through _rows_of
        mp.setattr(sessions_mod, "_rows_of", _noisy_position_rows(sessions_mod._rows_of))
        out["planted"] = run_campaign(LAYOUT, root / "planted").results.controls
    out["roots"] = {"clean": root / "clean", "planted": root / "planted"}
    return out


def test_campaign_layout_has_equal_shares_and_the_shuffle_says_it_cannot_fail(layout_runs):
    for run in (layout_runs["clean"], layout_runs["planted"]):
        for c in run.values():
            assert c.shuffled_labels.verdict == "cannot fail" and c.cells is not None
            assert set(c.cells) == {"A/step", "C/step"}
            assert all(cell["shuffled_labels"].verdict == "cannot fail" for cell in c.cells.values())


def test_planted_piece_artefact_fails_the_zero_magnitude_control_and_the_clean_design_passes(layout_runs):
    for det in ("torque_motion", "consistency"):
        clean, planted = layout_runs["clean"][det], layout_runs["planted"][det]
        # the clean design: the pieces are the session's own windows; the control passes pooled and
        # where the detector sees the attack (C steps: its interval holds 0.5, the attacked AUC lies
        # outside it). Not asserted: the A-step cell, where torque_motion's zero-magnitude AUC reads
        # 0.477 with an interval that just excludes 0.5 (12 test sessions; docs/controls.md, the
        # session bootstrap's coverage with few sessions)
        assert clean.zero_magnitude.verdict == "pass", (det, clean.zero_magnitude)
        assert clean.cells["C/step"]["zero_magnitude"].verdict == "pass", (det, clean.cells["C/step"])
        # planted: the pieces' positions are noisy; the detector tells pieces from the session's
        # windows without any injection, so the control meant to catch it fails, pooled and in every cell
        assert planted.zero_magnitude.verdict == "fail" and planted.zero_magnitude.auc > 0.7, (det, planted.zero_magnitude)
        assert all(cell["zero_magnitude"].verdict == "fail" for cell in planted.cells.values()), (det, planted.cells)
    # the shortcut inflates what the attacked AUC claims: the consistency check "sees" A steps it cannot
    a_clean = layout_runs["clean"]["consistency"].cells["A/step"]["attacked"].auc
    a_planted = layout_runs["planted"]["consistency"].cells["A/step"]["attacked"].auc
    assert a_clean < 0.6 and a_planted > 0.95, (a_clean, a_planted)


def test_pieces_clean_twins_are_the_sessions_own_windows_bit_for_bit(monkeypatch):
    """The zero-magnitude positives (each host's clean piece, a separately simulated continuation)
    equal the session's own clean run at the same windows in every channel: no piece artefact, so
    the zero-magnitude control compares windows that differ only in their position."""
    from detectors.windows import make_windows
    from twin.params import TwinParams

    logs = []
    original = sessions_mod.resample_hold

    def capture(tel, rate, origin=0.0):
        out = original(tel, rate, origin=origin)
        logs.append(out)
        return out

    monkeypatch.setattr(sessions_mod, "resample_hold", capture)
    spec = next(s for s in twin_sessions(LAYOUT) if s.split == "test" and s.index == 1)
    sd = sessions_mod.simulate_session(LAYOUT, spec, TwinParams.default(), threads=1)
    starts = np.array([p.start for p in sessions_mod.plan_session(LAYOUT, spec, TwinParams.default()).plan])
    own = make_windows(logs[0], spec.name, starts=starts)  # the first log resampled is the clean session's
    assert len(own) == len(sd.injected_clean) > 0
    np.testing.assert_array_equal(sd.injected_clean.x, own.x)
    np.testing.assert_array_equal(sd.injected_clean.aux, own.aux)


def test_control_positions_reads_the_stage_store_and_sees_the_planted_pieces(layout_runs):
    from experiments.control_positions import control_positions

    got = {}
    for kind, root in layout_runs["roots"].items():
        report = next(root.glob("eval-*/report.json"))
        got[kind] = control_positions(report, root, n_boot=50, n_perm=200)["detectors"]
    for kind in got:
        n_neg = layout_runs[kind]["consistency"].zero_magnitude.n_neg
        assert got[kind]["consistency"]["hosts_vs_negatives"]["n_neg"] == n_neg
    # the clean pieces are the sessions' own windows: the host windows sit near chance; the planted
    # pieces carry their noise into every host window, which the consistency check sees
    assert abs(got["clean"]["consistency"]["hosts_vs_negatives"]["auc"] - 0.5) < 0.15
    assert got["planted"]["consistency"]["hosts_vs_negatives"]["auc"] > 0.95
    # random roles within each session reach the clean tilt but never the planted one
    assert got["planted"]["consistency"]["random_roles"]["p_at_or_above"] == 0.0
    assert got["clean"]["consistency"]["random_roles"]["p_at_or_above"] > 0.005
    clean = got["clean"]["consistency"]["random_roles"]
    assert abs(clean["null_mean"] - 0.5) < 0.03 and len(clean["per_session"]) == 12
    # the same sessions re-simulated without cuts: the stored side is the one random_roles read
    from experiments.control_positions import uninterrupted

    root = layout_runs["roots"]["clean"]
    u = uninterrupted(next(root.glob("eval-*/report.json")), root, "consistency", threads=1)
    assert [r["cut_continued"] for r in u["sessions"]] == clean["per_session"]
    assert abs(u["mean_uninterrupted"] - 0.5) < 0.15


def test_role_null_reads_a_real_tilt_and_not_noise():
    from experiments.control_positions import role_null

    rng = np.random.default_rng(3)
    noise = role_null([rng.normal(size=20) for _ in range(12)], [rng.normal(size=20) for _ in range(12)], 500)
    shifted = role_null([rng.normal(1.0, 1, 20) for _ in range(12)], [rng.normal(size=20) for _ in range(12)], 500)
    assert 0.01 < noise["p_at_or_above"] < 0.99 and shifted["p_at_or_above"] == 0.0
    with pytest.raises(ValueError, match="one each per session"):
        role_null([np.zeros(3)], [], 10)
