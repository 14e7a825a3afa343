"""The clean-hours stage as executor jobs (one per load): the same chunk files and manifest byte
for byte in this process, on local worker processes and on Ray; a load that finished is never
redone; and the stage reports its physics efficiency from ticks it counted."""

from __future__ import annotations

import importlib.util
from dataclasses import replace
from pathlib import Path

import pytest
from tiny import TINY

from experiments.campaign.hours import HoursManifest, load_timing, simulate_hours
from experiments.executor import LocalExecutor, close, make_executor
from twin.params import TwinParams
from twin.timebase import TICKS_PER_S

CFG = replace(TINY, name="tiny-hours", calibration_hours=15 / 3600, measurement_hours=15 / 3600)
NO_RAY = importlib.util.find_spec("ray") is None


def _files(root: Path) -> dict[str, bytes]:
    """The stage's results: chunk files and manifest (not its run records)."""
    return {p.name: p.read_bytes() for p in sorted(root.iterdir())
            if p.suffix == ".npz" or p.name == "manifest.json"}


@pytest.fixture(scope="module")
def serial(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, HoursManifest]:
    root = tmp_path_factory.mktemp("serial")
    return root, simulate_hours(CFG, TwinParams.default(), root)


def test_hours_on_worker_processes_give_the_same_files_byte_for_byte(serial, tmp_path):
    root, manifest = serial
    ex = LocalExecutor(2)
    got = simulate_hours(CFG, TwinParams.default(), tmp_path, threads=1, executor=ex)
    assert got == manifest and len(manifest.files) >= 2
    assert _files(tmp_path) == _files(root)


def test_a_finished_load_is_not_redone_and_ticks_are_counted(serial, tmp_path):
    root, manifest = serial
    timing = load_timing(root)
    lane_s = {ln.load: 0.0 for ln in manifest.lanes}
    for ln in manifest.lanes:
        lane_s[ln.load] += ln.seconds
    for load, rec in timing.loads.items():  # every lane's ticks, its settle hold on top
        assert round(lane_s[load] * TICKS_PER_S) < rec.ticks <= round((lane_s[load] + 2.0) * TICKS_PER_S)
    for p in root.iterdir():  # a copy of the folder with the second load's work lost mid-way
        if p.name != "manifest.json" and not (p.name.startswith(f"load-{CFG.loads[1]}") or
                                              p.name.startswith(f"{CFG.loads[1]}-")):
            (tmp_path / p.name).write_bytes(p.read_bytes())
    again = simulate_hours(CFG, TwinParams.default(), tmp_path)
    assert again == manifest and _files(tmp_path) == _files(root)
    assert load_timing(tmp_path).resumed_loads == [CFG.loads[0]]


@pytest.mark.skipif(NO_RAY, reason='the optional extra is not installed: pip install -e ".[ray]"')
def test_hours_on_ray_give_the_same_files_byte_for_byte(serial, tmp_path):
    root, manifest = serial
    ex = make_executor("ray", workers=2)
    try:
        got = simulate_hours(CFG, TwinParams.default(), tmp_path, threads=1, executor=ex)
    finally:
        close(ex)
    assert got == manifest and _files(tmp_path) == _files(root)


def test_a_campaign_reports_each_stage_efficiency_and_is_the_same_on_workers(tmp_path):
    """Sessions and clean hours on two local workers: the in-process report's results, and per
    stage the ticks it stepped against the mj_step rate of the same run."""
    from experiments.campaign import run_campaign

    cfg = replace(CFG, name="tiny-eff", detectors=("torque_motion",), streams=("observation",), points=("A", "C"))
    local = run_campaign(cfg, tmp_path / "local", step_rate_seconds=0.5)
    eff = local.metadata.timings.efficiency
    assert set(eff) == {"sessions", "clean_hours"} and local.metadata.timings.mj_step_per_s > 0
    for stage in eff.values():
        assert stage["ticks"] > 0 and 0.0 < stage["efficiency"] < 1.5
        assert stage["limit_s"] == pytest.approx(stage["ticks"] * stage["substeps"]
                                                 / (stage["mj_step_per_s"] * stage["parallel"]))
        # probed at both ends: read against their mean, the range the efficiency at each probe
        before, after = stage["mj_step_probes"]
        assert stage["mj_step_per_s"] == pytest.approx((before + after) / 2)
        lo, hi = stage["efficiency_range"]
        assert lo <= stage["efficiency"] <= hi
        assert lo == pytest.approx(stage["efficiency"] * stage["mj_step_per_s"] / max(before, after))
    # the clean hours begin where the sessions' after-probe was taken: their before is that probe
    assert eff["clean_hours"]["mj_step_probes"][0] == eff["sessions"]["mj_step_probes"][1]
    assert eff["sessions"]["mj_step_probes"][0] == local.metadata.timings.mj_step_per_s
    workers = run_campaign(cfg, tmp_path / "workers", executor=LocalExecutor(2))
    assert workers.results == local.results
    assert workers.metadata.timings.efficiency["clean_hours"]["ticks"] == eff["clean_hours"]["ticks"]
    resumed = run_campaign(cfg, tmp_path / "workers")
    assert resumed.metadata.timings.efficiency == {}  # nothing simulated in this run
