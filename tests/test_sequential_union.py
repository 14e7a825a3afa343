"""The any-alarm monitor (issue 24 item 4: detectors.sequential.union, the sequential evaluation's
``sequential_cusum[any]``) and the re-evaluation of a finished run from its stage files
(experiments.sequential.evaluate.reevaluate, ``raven2-twin sequential --reevaluate``)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_sequential import tiny

from detectors.sequential import count_alarms, cusum, first_crossings, sequential_budget, union
from experiments.sequential.evaluate import UNION, monitors, reevaluate, run_sequential
from experiments.sequential.record import SequentialReport


def test_a_one_detector_union_is_the_plain_cusum():
    z = np.random.default_rng(1).normal(size=500) + 0.3
    for h in (None, 2.0, 5.0):
        p1, a1 = cusum(z, h)
        p2, a2 = cusum(union([z]), h)
        np.testing.assert_array_equal(p1, p2)
        np.testing.assert_array_equal(a1, a2)


def test_the_union_alarms_when_any_detector_passes_and_restarts_all():
    quiet = np.zeros(40)
    loud = np.zeros(40)
    loud[10:13] = 3.0  # S reaches 2.5 + 2.5 = 5.0 at index 11
    both = union([quiet, loud])
    path, alarms = cusum(both, 4.0)
    assert alarms.tolist() == [11] and path[11] == pytest.approx(5.0)
    assert path[12] == pytest.approx(2.5)  # both restarted at the alarm
    # without resets the union's first crossing of a threshold is the earliest of the detectors' own
    h = [1.0, 4.0]
    assert first_crossings(cusum(both)[0], h) == first_crossings(cusum(loud)[0], h) == [10, 11]
    assert first_crossings(cusum(quiet)[0], h) == [None, None]


def test_a_shared_threshold_holds_the_unions_budget_on_clean_streams():
    rng = np.random.default_rng(2)
    cal = [union([rng.normal(size=2400), rng.normal(size=2400)]) for _ in range(8)]
    meas = [union([rng.normal(size=2400), rng.normal(size=2400)]) for _ in range(8)]
    b = sequential_budget(cal, meas, 20.0, 100.0)
    assert b.calibration_decisions == 8 * 2400  # decisions, not detectors x decisions
    assert count_alarms(cal, b.threshold) <= 20 * 8  # 20/h over 8 hours at 2400 decisions per hour
    single = sequential_budget([z[0] for z in cal], [z[0] for z in meas], 20.0, 100.0)
    assert b.threshold > single.threshold  # two detectors need a higher shared threshold for the same budget


def test_weights_put_each_detector_in_units_of_its_own_threshold():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=300) + 0.6, rng.normal(size=300) + 0.4
    w = np.array([2.0, 5.0])
    u = union([a, b], w)
    # unweighted, reset-free paths: the weighted union's path is the largest of S_k / w_k
    want = np.maximum(cusum(a)[0] / 2.0, cusum(b)[0] / 5.0)
    np.testing.assert_allclose(cusum(u)[0], want, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="positive weights"):
        union([a, b], [1.0, 0.0])


def test_the_standardisers_inverse_returns_a_score_at_or_below_the_asked_z():
    from detectors.sequential import Standardiser

    std = Standardiser.fit(np.random.default_rng(4).gamma(2.0, size=700))
    for z in (-1.0, 0.0, 1.5, 3.0, 8.0, 50.0):
        s = std.score_at(z)
        assert std.z(np.array([s]))[0] <= z + 1e-9
    top = float(std.reference[-1])
    assert std.score_at(50.0) > top and std.z(np.array([std.score_at(50.0)]))[0] == pytest.approx(50.0)


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SequentialReport]:
    out = tmp_path_factory.mktemp("seq")
    cfg = replace(tiny("teleoperation"), detectors=("torque_motion", "control_law"), points=("A", "B"),
                  adaptive_points=("B", "B-consistent"))
    return out, run_sequential(cfg, out)


def test_the_evaluation_reports_the_union_beside_each_detector(finished):
    _, rep = finished
    assert monitors(("torque_motion", "control_law")) == ("torque_motion", "control_law", UNION)
    res = rep.results
    assert "sequential_cusum[any]" in res.sequential_budgets
    full_rate = {"command_jerk", "response_jerk", "control_law_rows"}
    assert {r.base_detector for r in res.rows} == {"torque_motion", "control_law", UNION} | full_rate
    assert {a.base_detector for a in res.adaptive} == {"torque_motion", "control_law", UNION} | full_rate
    # the row control-law check sees the B step (execution logging) on the first row after onset
    law_rows = [r for r in res.rows if r.detector == "full_rate[control_law_rows]" and r.point == "B"
                and r.budget_per_h == 100.0]
    assert law_rows and all(r.detection_probability == 1.0 for r in law_rows)
    assert max(r.delay_frames.max for r in law_rows) * 5 / res.row_rate_hz <= 2 / res.row_rate_hz + 1e-9
    # the union's budgets are set on the same clean decisions as each detector's
    dec = {n: b.budgets[0].calibration_decisions for n, b in res.sequential_budgets.items()}
    assert len(set(dec.values())) == 1, dec


def test_a_reevaluation_reproduces_every_row_without_simulating(finished, tmp_path):
    out, rep = finished
    again = reevaluate(rep, out)
    a, b = rep.to_json(), again.to_json()
    for k in ("rows", "goal", "adaptive", "sequential_budgets", "clean_trial_alarms", "keys", "campaign_keys"):
        assert a[k] == b[k], k
    assert "re-evaluated from its stage files" in again.metadata.timings.note
    # a stage file missing: named, not simulated
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    victim = next(copy.glob("sequential-adaptive-*/adaptive-B.npz"))
    victim.unlink()
    with pytest.raises(FileNotFoundError, match=r"adaptive-B\.npz"):
        reevaluate(rep, copy)


def test_the_cli_reevaluates_and_refuses_a_configuration(finished, tmp_path):
    from experiments.cli import main

    out, rep = finished
    src = tmp_path / "src.json"
    src.write_text(json.dumps(rep.to_json()))
    dst = tmp_path / "re.json"
    assert main(["sequential", "--reevaluate", str(src), "--out", str(out), "--json", str(dst)]) == 0
    got = json.loads(dst.read_text())
    assert got["rows"] == json.loads(json.dumps(rep.to_json()))["rows"] and "(stages by: " in got["command"]
    assert main(["sequential", "--reevaluate", str(src), "--out", str(out), "--json", str(dst), "--sessions", "2"]) == 2
    assert main(["sequential", "--reevaluate", str(src), "--mode", "autonomous", "--out", str(out),
                 "--json", str(dst)]) == 2


def test_the_adaptive_torque_ramp_stays_within_the_control_law_bound(finished):
    """Issue 24 item 3: beside every B row against the control-law check (and the union over it)
    an analytic bound that the simulated ramp must not exceed; no bound where the check is blind
    (B-consistent) or has nothing to say (the torque-motion residual)."""
    _, rep = finished
    rows = rep.results.adaptive
    bounded = [a for a in rows if a.point == "B" and a.base_detector in ("control_law", UNION, "control_law_rows")
               and a.threshold is not None]
    assert {a.base_detector for a in bounded} == {"control_law", UNION, "control_law_rows"}
    for a in bounded:
        assert a.bound_tip_mm is not None and "control-law check" in a.bound
        assert a.undetected_tip_mm is not None and a.undetected_tip_mm <= a.bound_tip_mm, a
    assert all(a.bound is None for a in rows if a.point == "B-consistent"
               or a.base_detector in ("torque_motion", "command_jerk", "response_jerk"))
