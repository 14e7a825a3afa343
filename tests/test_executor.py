"""The executor interface: same results in job order wherever the jobs run; each finished job
reported as it finishes (so stages can write it at once)."""

import importlib.util

import numpy as np
import pytest

from calibration.fit import clean_telemetry
from experiments.executor import LocalExecutor, close, make_executor
from twin.commands import teleop
from twin.params import TwinParams

#: Real twin jobs (a package function, as a cluster worker must import it): clean telemetry of short runs.
_simulate = clean_telemetry
JOBS = [(TwinParams(), [teleop(seconds, seed=seed)]) for seed, seconds in ((3, 0.4), (1, 0.3), (2, 0.5))]


def test_local_executors_agree_bit_for_bit_and_report_each_job():
    serial = LocalExecutor(1)
    done: list[int] = []
    a = serial.run(_simulate, JOBS, on_done=lambda i, _r: done.append(i))
    assert sorted(done) == [0, 1, 2] and [len(x[0]) for x in a] == [400, 300, 500]
    b = LocalExecutor(2).run(_simulate, JOBS)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[0].jpos, y[0].jpos)


def test_bad_executor_names_and_worker_counts_are_refused():
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor("dask")
    with pytest.raises(ValueError, match="workers"):
        LocalExecutor(0)


NO_RAY = importlib.util.find_spec("ray") is None


@pytest.mark.skipif(NO_RAY, reason='the optional extra is not installed: pip install -e ".[ray]"')
def test_ray_executor_gives_the_local_results():
    ex = make_executor("ray", workers=2)
    try:
        done: list[int] = []
        got = ex.run(_simulate, JOBS, on_done=lambda i, _r: done.append(i))
        assert sorted(done) == [0, 1, 2] and ex.describe()["executor"] == "ray"
    finally:
        close(ex)
    for x, y in zip(LocalExecutor(1).run(_simulate, JOBS), got):
        np.testing.assert_array_equal(x[0].jpos, y[0].jpos)


@pytest.mark.skipif(NO_RAY, reason='the optional extra is not installed: pip install -e ".[ray]"')
def test_a_campaign_on_ray_gives_the_local_campaigns_report(tmp_path):
    """The campaign's sessions as Ray tasks on a local instance: the same results bit for bit
    (the timings and paths are the report's metadata), and a rerun on the local executor resumes
    every session."""
    from dataclasses import replace

    from tiny import TINY

    from experiments.campaign import run_campaign

    cfg = replace(TINY, name="tiny-exec", detectors=("torque_motion",), streams=("observation",), points=("A", "C"))
    local = run_campaign(cfg, tmp_path / "local")
    ex = make_executor("ray", workers=2)
    try:
        remote = run_campaign(cfg, tmp_path / "ray", executor=ex)
    finally:
        close(ex)
    assert remote.results == local.results
    again = run_campaign(cfg, tmp_path / "ray", executor=LocalExecutor(2))
    assert not any(s.startswith("session") for s in again.metadata.computed) and again.results == local.results
