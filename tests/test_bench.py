"""The benchmark command's figures on a small budget of the same code path."""

import pytest

from experiments.benchmarks.throughput import benchmark


def test_benchmark_reports_every_engine_against_the_same_runs_physics_rate():
    fig = benchmark(seconds=0.3, threads=1, python_seconds=0.1, detector_latency=False)
    for key in ("mj_step_per_s", "batched_ticks_per_s", "autonomous_ticks_per_s", "python_ticks_per_s"):
        assert fig[key] > 0, key
    # the same trials' cost ratio, read from the two engines' figures (which is faster is a measurement
    # of the bench, not something a test on a shared machine can hold: the ratio is 1.2-1.8 in bench.json)
    assert fig["batched_over_autonomous"] == pytest.approx(fig["batched_ticks_per_s"] / fig["autonomous_ticks_per_s"],
                                                           rel=1e-12)
    assert fig["autonomous_realtime_factor"] == fig["autonomous_ticks_per_s"] / 1000.0
    assert fig["trials"] == 4 and fig["detector_latency"] is None
    assert fig["rig"] == "public-logs"  # the shipped parameter file's build
    # the CPU-time figures (steadier on a shared machine) of the same runs
    assert fig["mj_step_per_cpu_s"] > 0 and set(fig["cpu_s"]) == {"batched", "batched_1_thread", "autonomous"}
    assert all(e > 0 for e in fig["cpu_efficiency"].values())
    assert fig["autonomous_over_batched_cpu"] == fig["cpu_s"]["autonomous"] / fig["cpu_s"]["batched"]
    assert fig["efficiency"]["batched_1_thread"]["parallel"] == 1
    # the physics of the same number of threads stepped at once, and the engine against it
    assert fig["mj_step_threads_per_s"] > 0
    assert fig["threads_scaling"] == pytest.approx(fig["mj_step_threads_per_s"] / (fig["mj_step_per_s"] * fig["threads"]),
                                                   rel=1e-12)
    assert fig["batched_efficiency_vs_threads_rate"] == pytest.approx(
        fig["batched_ticks_per_s"] * fig["substeps"] / fig["mj_step_threads_per_s"], rel=1e-12)
    # where the batched run's wall went: inside the rollouts (each thread's group) and around them
    for r in fig["rounds"]:
        inside = max(r["batched_rollout_s"])
        assert len(r["batched_rollout_s"]) == 1 and 0 < inside <= r["batched_wall_s"]  # one thread: one group
        assert r["batched_outside_rollout_s"] == pytest.approx(r["batched_wall_s"] - inside, rel=1e-12)
        assert r["batched_rollout_efficiency"] >= r["batched_efficiency"]
        # the batched run is read against the probes on either side of it, the later engines against the next two
        assert r["batched_mj_step_per_s"] == pytest.approx((r["mj_step_per_s"] + r["mj_step_after_batched_per_s"]) / 2,
                                                           rel=1e-12)
        assert r["later_mj_step_per_s"] == pytest.approx((r["mj_step_after_batched_per_s"] + r["mj_step_end_per_s"]) / 2,
                                                         rel=1e-12)
        assert r["batched_efficiency"] == pytest.approx(
            r["batched_efficiency_at_start_probe"] * r["mj_step_per_s"] / r["batched_mj_step_per_s"], rel=1e-12)
    probes = fig["mj_step_probes_per_s"]
    assert fig["efficiency"]["batched"]["mj_step_probes"] == [probes["start"], probes["after_batched"]]
    assert fig["efficiency"]["autonomous"]["mj_step_probes"] == [probes["after_batched"], probes["end"]]
    assert fig["physics_limit_ticks_per_s"] == pytest.approx(
        fig["efficiency"]["batched"]["mj_step_per_s"] * fig["threads"] / fig["substeps"], rel=1e-12)


def test_benchmark_runs_the_rig_it_is_given():
    fig = benchmark(seconds=0.1, threads=1, python_seconds=0.05, detector_latency=False, rig="legacy", repeats=2)
    assert fig["rig"] == "legacy" and fig["batched_ticks_per_s"] > 0
    # each round keeps its own rate and walls; the top-level figures are their medians
    assert len(fig["rounds"]) == 2
    assert fig["mj_step_per_s"] == sum(r["mj_step_per_s"] for r in fig["rounds"]) / 2


def test_the_bit_check_finds_a_changed_last_bit_and_nothing_in_a_rerun(tmp_path):
    # experiments.benchmarks.engine_bits backs every "byte-identical" claim of a speed change
    import numpy as np

    from experiments.benchmarks.engine_bits import differences, main, scenarios

    saved = scenarios(quick=True)
    assert len(saved) > 100 and not differences(saved, scenarios(quick=True))  # deterministic, same process
    name = next(k for k in saved if k.endswith("/tau_law"))
    nudged = dict(saved, **{name: np.nextafter(saved[name], np.inf)})
    assert differences(saved, nudged) == [name]
    assert differences(saved, {k: v for k, v in saved.items() if k != name}) == [name]
    path = tmp_path / "bits.npz"
    assert main(["save", str(path), "--quick"]) == 0 and main(["compare", str(path), "--quick"]) == 0


def test_the_autonomous_split_accounts_for_the_whole_run_and_restores_what_it_wrapped():
    """The parts of autonomous mode's wall time (experiments.benchmarks.autonomous_split) on a small
    budget: each measured (the rollouts and the engine's Python are the calls the run makes, not zero),
    summing to the run's wall time, and the wrapped functions put back afterwards."""
    import twin.autonomous as autonomous
    import twin.replay as replay
    from experiments.benchmarks.autonomous_split import PARTS, split

    before = (replay._timed_rollout, autonomous.step_batched, autonomous.record_segments)
    res = split(trials=2, seconds=0.3, rounds=1)
    r = res["rounds"][0]
    assert all(r[k] > 0 for k in PARTS)
    assert sum(r[k] for k in PARTS) == pytest.approx(r["autonomous_wall_s"], rel=1e-9)
    assert r["autonomous_over_batched"] == r["autonomous_wall_s"] / r["batched_wall_s"]
    assert (replay._timed_rollout, autonomous.step_batched, autonomous.record_segments) == before


def test_the_batched_split_accounts_for_each_thread_and_restores_what_it_wrapped():
    """The parts of the batched engine's wall time per group thread (experiments.benchmarks.batched_split)
    on a small budget: every part measured, the parts of a thread summing to its chunk loop and record,
    and the wrapped functions put back afterwards."""
    import twin.replay as replay
    from experiments.benchmarks.batched_split import CALLS, PARTS, split

    before = [getattr(where, name) for where, name, _ in CALLS]
    res = split(trials=4, seconds=0.3, rounds=1, threads=2)
    r = res["rounds"][0]
    assert set(r["threads"]) == {"raven-groups_0", "raven-groups_1"}  # a group per thread
    for parts in r["threads"].values():
        assert all(parts["wall"][k] > 0 for k in PARTS) and parts["wall"]["loop"] > 0
        assert all(parts["cpu"][k] <= parts["wall"][k] + 1e-3 for k in ("rollouts", "record"))
    slow = r["threads"][r["slowest"]]["wall"]
    assert sum(slow.values()) + r["outside_groups_s"] == pytest.approx(r["wall_s"], rel=1e-9)
    assert [getattr(where, name) for where, name, _ in CALLS] == before
    assert replay._ChunkedGravity.chunk is before[3]
