"""The benchmark command's figures on a small budget of the same code path."""

from experiments.benchmarks.throughput import benchmark


def test_benchmark_reports_every_engine_against_the_same_runs_physics_rate():
    fig = benchmark(seconds=0.3, threads=1, python_seconds=0.1, detector_latency=False)
    for key in ("mj_step_per_s", "batched_ticks_per_s", "autonomous_ticks_per_s", "python_ticks_per_s"):
        assert fig[key] > 0, key
    # the autonomous mode runs the same trials' physics plus its controller's continued calls
    assert fig["batched_over_autonomous"] > 1.0
    assert fig["autonomous_realtime_factor"] == fig["autonomous_ticks_per_s"] / 1000.0
    assert fig["trials"] == 4 and fig["detector_latency"] is None
    assert fig["rig"] == "public-logs"  # the shipped parameter file's build


def test_benchmark_runs_the_rig_it_is_given():
    fig = benchmark(seconds=0.1, threads=1, python_seconds=0.05, detector_latency=False, rig="legacy")
    assert fig["rig"] == "legacy" and fig["batched_ticks_per_s"] > 0
