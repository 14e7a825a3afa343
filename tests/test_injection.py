"""Injection patterns as docs/design.md defines them."""

import numpy as np
import pytest

from twin.injection import Injection, servo_joint_stiffness, torque_for_deviation
from twin.params import ServoGains

t = np.arange(0, 2, 1e-3)


def test_step_holds_the_magnitude_from_onset():
    p = Injection("A", "step", 0, 0.01, 0.5).profile(t)
    assert np.all(p[t < 0.5] == 0) and np.all(p[t >= 0.5] == 0.01)


def test_ramp_reaches_the_magnitude_at_the_window_end():
    inj = Injection("C", "ramp", 1, 0.02, 0.5, end=0.727)
    p = inj.profile(t)
    assert np.all(p[t < 0.5] == 0)
    assert p[np.searchsorted(t, 0.727)] == pytest.approx(0.02, rel=1e-3)
    rising = (t >= 0.5) & (t <= 0.727)
    assert np.all(np.diff(p[rising]) > 0)
    assert np.all(p[t >= 0.727] == pytest.approx(0.02, rel=1e-3))  # holds after the end


def test_noise_rms_over_the_corrupted_span_is_the_magnitude():
    inj = Injection("C", "noise", 0, 0.003, 0.5, seed=2)
    p = inj.profile(t)
    assert np.all(p[t < 0.5] == 0)
    assert np.sqrt(np.mean(p[t >= 0.5] ** 2)) == pytest.approx(0.003, rel=1e-12)
    assert abs(np.mean(p[t >= 0.5])) < 0.001
    np.testing.assert_array_equal(p, inj.profile(t))
    assert not np.array_equal(p, Injection("C", "noise", 0, 0.003, 0.5, seed=3).profile(t))


def test_joint_offsets_touch_one_joint():
    off = Injection("A", "step", 2, 0.001, 0.0).joint_offsets(t)
    assert off.shape == (len(t), 7) and np.all(off[:, [0, 1, 3, 4, 5, 6]] == 0)


def test_torque_for_deviation_uses_the_servo_stiffness():
    g = ServoGains()
    assert servo_joint_stiffness(0, g) == pytest.approx(0.30 * 136.20)
    assert torque_for_deviation(0, np.radians(1), g) == pytest.approx(0.30 * 136.20 * np.radians(1))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"point": "D"}, "injection point"),
        ({"pattern": "sine"}, "pattern"),
        ({"joint": 7}, "joint 7"),
        ({"magnitude": float("nan")}, "finite"),
        ({"onset": -1.0}, "onset"),
        ({"pattern": "ramp"}, "ramp needs end"),
    ],
)
def test_bad_injections_say_what_is_wrong(kwargs, match):
    args = {"point": "A", "pattern": "step", "joint": 0, "magnitude": 0.01, "onset": 0.5} | kwargs
    with pytest.raises(ValueError, match=match):
        Injection(**args)


def test_check_feasible_refuses_what_the_robot_cannot_execute():
    from twin.commands import sweep
    from twin.injection import InfeasibleInjection, check_feasible
    from twin.params import TwinParams

    cmds, gains = sweep(3.0, seed=0), TwinParams.default().gains
    check_feasible(Injection("C", "step", 0, float(np.radians(0.1)), 1.0), cmds, gains)  # feasible: no error
    with pytest.raises(InfeasibleInjection, match="e-stop level of 20000 counts"):
        check_feasible(Injection("B", "step", 0, 6.0, 1.0), cmds, gains)
    with pytest.raises(InfeasibleInjection, match=r"outside its software limits \[0, 90\] deg"):
        check_feasible(Injection("A", "step", 0, float(np.radians(80.0)), 1.0), cmds, gains)


def test_the_python_api_refuses_what_simulate_refuses_before_any_physics():
    """run_trial(s) make simulate's feasibility check (twin.injection.check_feasible) unless told not to."""
    from twin.commands import sweep
    from twin.injection import InfeasibleInjection
    from twin.trial import run_trial, run_trials

    cmds = sweep(1.0, seed=0)
    with pytest.raises(InfeasibleInjection, match="e-stop level"):
        run_trial(cmds, Injection("B", "step", 0, 6.0, 0.5))
    with pytest.raises(InfeasibleInjection, match="software limits"):
        run_trials(cmds, [None, Injection("A", "step", 0, float(np.radians(80.0)), 0.5)])
    res = run_trial(cmds, Injection("B", "step", 0, 6.0, 0.5), feasible_only=False)  # on request it runs: the e-stop trips
    assert res.attacked_run.estop_s is not None and res.clean_run.estop_s is None


@pytest.mark.parametrize(
    ("inj", "flags", "error", "cause"),
    [
        (Injection("C", "step", 0, float(np.radians(0.5)), 1.5), ["--inject", "C", "--magnitude-deg", "0.5", "--onset", "1.5"],
         "OutsideSession", "must lie in the session [0, 1.0) s"),
        (Injection("A", "ramp", 0, float(np.radians(0.1)), 0.5, end=1.5),
         ["--inject", "A", "--pattern", "ramp", "--magnitude-deg", "0.1", "--onset", "0.5", "--ramp-end", "1.5"],
         "OutsideSession", "1.5 s must lie after the onset (0.5 s) and within the session (1.0 s)"),
        (Injection("B", "step", 0, 6.0, 0.5), ["--inject", "B", "--magnitude-nm", "6", "--onset", "0.5"],
         "InfeasibleInjection", "e-stop level of 20000 counts"),
        (Injection("A", "step", 0, float(np.radians(80.0)), 0.5), ["--inject", "A", "--magnitude-deg", "80", "--onset", "0.5"],
         "InfeasibleInjection", "outside its software limits [0, 90] deg"),
    ],
)
def test_the_python_api_refuses_each_injection_simulate_refuses_for_the_same_cause(tmp_path, capsys, inj, flags, error, cause):
    """twin.injection.check_feasible is the one check: run_trial raises what ``simulate`` turns into exit 2."""
    import twin.injection
    from experiments.cli import main
    from twin.commands import sweep
    from twin.trial import run_trial

    with pytest.raises(getattr(twin.injection, error)) as exc:
        run_trial(sweep(1.0, seed=0), inj)
    assert cause in str(exc.value)
    assert main(["simulate", "--duration", "1", "--out", str(tmp_path / "x.csv"), *flags]) == 2
    assert cause in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_check_timing_names_the_field_at_fault():
    from twin.injection import OutsideSession, check_timing

    check_timing(0.0, None, 1.0)
    check_timing(0.5, 1.0, 1.0)  # a ramp may reach its magnitude on the last tick
    for onset, end, field in ((1.0, None, "onset"), (-0.1, None, "onset"), (0.5, 0.5, "end"), (0.5, float("nan"), "end"),
                              (0.5, 1.01, "end")):
        with pytest.raises(OutsideSession) as exc:
            check_timing(onset, end, 1.0)
        assert exc.value.field == field
