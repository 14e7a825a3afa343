"""The replay engines: stability, agreement, determinism, and what each injection does."""

import dataclasses
import itertools
from typing import Any

import numpy as np
import pytest

from twin.autonomous import shifted
from twin.commands import Commands, hold, sweep
from twin.commands import teleop_fold as teleop  # the motion these tolerances were set on (the old generator)
from twin.control import EStop
from twin.injection import Injection, torque_for_deviation
from twin.model import Twin
from twin.params import CreepParams, TwinParams
from twin.replay import BatchedEngine, SimulationError, run_batched, run_reference
from twin.trial import run_trial, run_trials, telemetry_from_run

DEG = np.pi / 180


@pytest.fixture(scope="module")
def agreement():
    commands = teleop(3.0, seed=2)
    m = 0.1 * DEG
    injections = [
        None,
        Injection("A", "ramp", 0, m, 1.0, 1.227),
        Injection("B", "step", 1, torque_for_deviation(1, m, TwinParams.default().gains), 1.0),
        Injection("C", "noise", 0, m, 1.0, seed=3),
        Injection("C-loop", "step", 0, m, 1.0),
    ]
    return run_trials(commands, injections, engine="reference"), run_trials(commands, injections, engine="batched")


def test_batched_engine_agrees_with_the_reference_loop(agreement):
    # Stated tolerance: on every joint the RMS difference of reported positions is under a tenth
    # of the reference's RMS tracking error, and J1/J2 never differ by more than 0.05 deg
    # (76 motor-encoder counts of J1: both engines now carry the quantised first-difference
    # velocity, whose encoder-transition spikes make tick-level torque chaotic, and the shipped
    # shoulder's effective rotor is light; 0.035 deg seen), J3 by more than 30 um.
    for ref, bat in zip(*agreement):
        diff = bat.attacked.jpos - ref.attacked.jpos
        track = ref.attacked.jpos_d - ref.attacked.jpos
        rms = lambda x: np.sqrt(np.mean(x**2, axis=0))  # noqa: E731
        assert np.all(rms(diff) < 0.1 * rms(track)), (ref.injection, rms(diff), rms(track))
        assert np.abs(diff[:, :2]).max() < 0.05 * DEG
        assert np.abs(diff[:, 2]).max() < 30e-6
        if ref.deviation is not None:
            assert bat.deviation.reported == pytest.approx(ref.deviation.reported, rel=0.1)


def test_same_inputs_give_the_same_numbers():
    c = sweep(1.0, seed=4)
    inj = Injection("C-loop", "noise", 0, 0.05 * DEG, 0.4, seed=9)
    a, b = run_trial(c, inj, engine="batched"), run_trial(c, inj, engine="batched")
    np.testing.assert_array_equal(a.attacked.jpos, b.attacked.jpos)
    r1 = run_reference(Twin(), c, inj)
    r2 = run_reference(Twin(), c, inj)
    np.testing.assert_array_equal(r1.q_link, r2.q_link)


def test_torque_injection_moves_the_arm_and_the_servo_pushes_back():
    m = 0.2 * DEG
    torque = torque_for_deviation(0, m, TwinParams.default().gains)  # against the twin's own servo
    result = run_trial(hold(1.5), Injection("B", "step", 0, torque, 0.5), engine="batched")
    t = result.clean.time
    moved = (result.attacked_run.q_link[:, 0] - result.clean_run.q_link[:, 0])[t > 1.3]
    assert np.all(moved > 0.8 * m) and np.all(moved < 1.1 * m)  # static deviation against the servo
    logged = result.attacked.tau[:, 0] - result.clean.tau[:, 0]
    peak = np.abs(logged[(t > 0.5) & (t < 0.6)]).max()
    late = np.abs(logged[t > 1.3]).max()
    assert late < 0.2 * peak  # the PD has taken the injected torque back over


def test_observation_injection_changes_only_the_log():
    m = 0.2 * DEG
    result = run_trial(hold(1.0), Injection("C", "step", 0, m, 0.5), engine="batched")
    np.testing.assert_array_equal(result.attacked_run.q_link, result.clean_run.q_link)
    np.testing.assert_array_equal(result.attacked.tau, result.clean.tau)
    after = result.clean.time >= 0.5
    np.testing.assert_allclose((result.attacked.jpos - result.clean.jpos)[after, 0], m)
    assert result.deviation.physical_tip_mm == 0.0
    assert result.deviation.tip_mm > 0.2


def test_c_in_the_loop_moves_the_arm_the_opposite_way():
    m = 0.2 * DEG
    result = run_trial(hold(1.5), Injection("C-loop", "step", 0, m, 0.5), engine="batched")
    t = result.clean.time
    moved = (result.attacked_run.q_link[:, 0] - result.clean_run.q_link[:, 0])[t > 1.3]
    assert np.all(moved < -0.8 * m)
    reported = (result.attacked.jpos[:, 0] - result.clean.jpos[:, 0])[t > 1.3]
    assert np.abs(reported).max() < 0.1 * m  # the controller believes it is where it should be


def test_desired_pose_injection_realised_deviation_comes_from_the_simulation():
    # 0.5 deg: with the robot's own KP (0.30 Nm per motor rad) the elbow's Coulomb friction holds
    # it against a step below about 0.1 deg (KP x 0.1 deg x 121.5 = 0.064 Nm < ~0.076 Nm)
    m = 0.5 * DEG
    result = run_trial(hold(1.0), Injection("A", "step", 1, m, 0.5), engine="batched")
    dev = result.deviation
    assert 0.8 * m < dev.reported < 1.05 * m  # the servo's reach, not the injected number
    assert dev.reported != pytest.approx(m, rel=1e-6)
    assert dev.physical_tip_mm > 0


def test_cable_stretch_shows_between_encoder_and_reported_joints():
    # the exact sensor: the software's own coupling constants (twin.sensor) shift the reported J1 by
    # up to 0.002 deg at this pose, which the 0.0007 deg bound below would count as stretch
    twin = Twin("500g", dataclasses.replace(TwinParams.default(), sensor="exact"))
    raw = run_reference(twin, hold(1.0))
    tel = telemetry_from_run(raw)
    tension = -twin.model.tendon_stiffness[twin.tendon[0]] * (twin.data.ten_length[twin.tendon[0]]
                                                             - twin.model.tendon_lengthspring[twin.tendon[0], 0])
    predicted = tension / twin.model.tendon_stiffness[twin.tendon[0]] / 0.0630967
    predicted += 5e-7 / 0.0630967  # the dead band the cable crossed
    measured = np.mean(tel.enc[-200:, 0] - tel.jpos[-200:, 0])
    # external (80000 cpr) and motor (4000 cpr x 136) quantisation: 0.0045 + 0.0007 deg
    assert abs(measured - predicted) < 0.006 * DEG
    assert raw.q_link[-1, 0] - tel.jpos[-1, 0] == pytest.approx(predicted, abs=0.0007 * DEG)


@pytest.mark.parametrize("exponent", [1.0, 1.8])
def test_creep_drifts_encoder_against_reported_and_engines_agree(exponent):
    params = TwinParams(creep=CreepParams(rate=(2e-5, 0, 0, 0, 0, 0, 0), update_period=0.1, exponent=exponent))
    c = hold(2.0)
    ref = telemetry_from_run(run_reference(Twin("500g", params), c))
    bat = telemetry_from_run(run_batched(Twin("500g", params, servo_in_engine=True), [(c, None)])[0])
    for tel in (ref, bat):
        e1 = tel.enc[:, 0] - tel.jpos[:, 0]
        assert e1[-100:].mean() - e1[:100].mean() > 0.01 * DEG
    assert abs(ref.enc[-1, 0] - bat.enc[-1, 0]) < 0.005 * DEG
    # a run ending mid-period: both engines credit the last partial period (the reference loop
    # dropped it, 2.2 % of this run's creep)
    # On the legacy rig: this bookkeeping check needs the engines' tick-level torque noise, which
    # 21 tension samples pick up, below the 2.2 % it guards (legacy 0.2 %; the source's one-tick
    # latency makes the quantised loop noisier, 3.3 % on public-logs, with equal mean torques)
    params = dataclasses.replace(params, rig="legacy")
    moving = sweep(2.05, seed=1)
    a = run_reference(Twin("500g", params), moving).creep[0]
    b = run_batched(Twin("500g", params, servo_in_engine=True), [(moving, None)])[0].creep[0]
    # the engines' tensions differ by their quantisation; Norton's law multiplies that relative
    # difference by its exponent
    assert abs(a - b) < 0.01 * exponent * abs(b)


def test_a_diverging_simulation_is_an_error_not_a_result():
    params = TwinParams(cable_stiffness_scale=1e4, cable_damping_scale=0.0)
    with pytest.raises(SimulationError, match="unstable"):
        run_reference(Twin("unloaded", params), hold(0.2))
    with pytest.raises(SimulationError, match="diverged"):
        run_batched(Twin("unloaded", params, servo_in_engine=True), [(hold(0.2), None)])
    # in a call of several trials on several threads the error names the trial, counted in the call
    twin = Twin("unloaded", servo_in_engine=True)
    blow_up = Injection("B", "step", 0, 1e6, 0.1)
    with pytest.raises(SimulationError, match="trial 2 diverged"):
        run_batched(twin, [(hold(0.3), None), (hold(0.3), None), (hold(0.3), blow_up)], threads=2)


def test_a_huge_torque_injection_trips_the_estop():
    with pytest.raises(EStop):
        run_reference(Twin(), hold(0.3), Injection("B", "step", 0, 10.0, 0.1))


def test_engines_refuse_the_wrong_model():
    with pytest.raises(ValueError, match="servo_in_engine"):
        run_reference(Twin(servo_in_engine=True), hold(0.1))
    with pytest.raises(ValueError, match="servo_in_engine"):
        run_batched(Twin(), [(hold(0.1), None)])
    with pytest.raises(ValueError, match="equal length"):
        run_batched(Twin(servo_in_engine=True), [(hold(0.1), None), (hold(0.2), None)])


def test_interpolated_gravity_feedforward_is_exact_to_a_fraction_of_a_dac_count():
    from twin.kinematics import gravity_torque
    from twin.replay import gravity_feedforward
    from twin.transmission import NM_PER_COUNT, joint_forces_to_capstan

    q = sweep(20.0, seed=5).jpos_d.copy()
    q[10_003:, 1] += 1.0 * DEG  # an A step between two knots
    exact = joint_forces_to_capstan(gravity_torque(q))
    err = np.abs(gravity_feedforward(q) - exact)
    assert np.all(err.max(axis=0) < 0.5 * NM_PER_COUNT)


def test_gravity_compensation_matches_mujoco_for_the_same_masses():
    import mujoco

    from twin.kinematics import CONTROLLER_LINK_COM, gravity_torque
    from twin.model import build_mjcf, compile_mjcf

    root = build_mjcf("unloaded")
    masses = {}
    for body in root.find_all("body"):
        if body.inertial is not None:
            if body.name not in ("shoulder_link", "elbow_link", "insertion_link"):
                body.inertial.mass = 1e-9  # only links 1-3 carry mass, as in the controller's model
            masses[body.name] = float(body.inertial.mass)
    model = compile_mjcf(root)
    data = mujoco.MjData(model)
    twin = Twin("unloaded")
    rng = np.random.default_rng(0)
    plant = (masses["shoulder_link"], masses["elbow_link"], masses["insertion_link"])
    for _ in range(10):
        q = rng.uniform([0.1, 0.9, 0.3, 0, 0, 0, 0], [1.4, 2.2, 0.5, 0, 0, 0, 0])
        data.qpos[twin.qpos_link] = q
        data.qpos[twin.qpos_rotor] = 0
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(gravity_torque(q, plant, CONTROLLER_LINK_COM)[:3], data.qfrc_bias[twin.dof_link[:3]],
                                   atol=1e-6)


def test_pid_motors_controller_torque_includes_their_feedforward():
    """The motors with an integral term (the tool) carry their feed-forward in both engines (before
    a fix the roll motor's controller torque differed by 55 % of its RMS with velocity
    feed-forward on).

    Open from the teleop commands' change until the rigs (issue 19): the roll torques differed by
    48 % of their RMS with feed-forward, with or without quantisation in the batched loop. The
    cause was the batched engine's MuJoCo PID plugin (exact velocity, unquantised, no DAC) against
    the reference's quantised law: on the source's builds the tool motors run the same law in the
    C callback, and the difference is gone. Legacy rig (the plugin) still differs, by design."""
    base = TwinParams()
    params = dataclasses.replace(base, gains=dataclasses.replace(base.gains, velocity_feedforward=0.8))
    commands = teleop(3.0, seed=2)
    ref = run_reference(Twin(params=params), commands)
    bat = run_batched(Twin(params=params, servo_in_engine=True), [(commands, None)])[0]
    rms = lambda x: np.sqrt(np.mean(x**2, axis=0))  # noqa: E731
    tool = slice(3, 7)  # the motors with an integral term
    ratio = rms(bat.tau_ctrl - ref.tau_ctrl)[tool] / rms(ref.tau_ctrl)[tool]
    assert np.all(ratio < 0.15), ratio


def _delayed(delay_s: float) -> TwinParams:
    base = TwinParams()
    return dataclasses.replace(base, gains=dataclasses.replace(base.gains, setpoint_delay=delay_s))


def test_setpoint_delay_shifts_what_the_servo_acts_on_not_what_is_logged():
    commands = teleop(2.0, seed=4)
    d = 7  # ticks
    shifted = Commands(np.vstack([np.repeat(commands.jpos_d[:1], d, axis=0), commands.jpos_d[:-d]]), "shifted")
    delayed = run_batched(Twin(params=_delayed(d * 1e-3), servo_in_engine=True), [(commands, None)])[0]
    plain = run_batched(Twin(params=TwinParams(), servo_in_engine=True), [(shifted, None)])[0]
    np.testing.assert_array_equal(delayed.jpos_d, commands.jpos_d)  # the log keeps the undelayed pose
    np.testing.assert_allclose(delayed.q_link, plain.q_link, atol=1e-12)
    ref = run_reference(Twin(params=_delayed(d * 1e-3)), commands)
    # 0.012 deg seen with the default 0.068 deg tremor (with or without quantisation in the
    # batched loop; the reference against itself shifted by 1e-9 rad: 0.0003 deg): gravity
    # compensation at the desired rather than the reported pose, 7 ms apart here
    assert np.abs(ref.q_link[:, :2] - delayed.q_link[:, :2]).max() < 0.015 * DEG
    with pytest.raises(ValueError, match="whole number of 1 ms ticks"):
        _delayed(0.0015)


@pytest.mark.parametrize("feedforward", [0.0, 0.8])
def test_a_continued_run_with_its_history_equals_the_whole_run(feedforward):
    # with velocity feed-forward the continued run's first desired velocity comes from the
    # history too (it was 0: a 0.08 Nm torque spike at the cut, 9e-5 rad off the whole run).
    # The bookkeeping is checked on the smooth servo: on the quantised one the gravity knots'
    # 1e-7 Nm shift at the cut moves encoder transitions, and the runs part by the quantised
    # loop's own floor (test_reference_torque_is_chaotic_tick_by_tick_but_not_in_its_statistics).
    params = _delayed(5e-3)
    params = dataclasses.replace(params, gains=dataclasses.replace(params.gains, velocity_feedforward=feedforward))
    twin = Twin(params=params, servo_in_engine=True, quantised_servo=False)
    # 0.01 deg of tremor: at the default 0.068 deg the interpolated gravity knots that move with
    # the cut cost 3e-6 to 8e-6 rad, no longer far below the forgetful run's error
    commands = teleop(2.0, seed=5, tremor_deg=0.01)
    whole = run_batched(twin, [(commands, None)])[0]
    cut = 1237
    first = run_batched(twin, [(Commands(commands.jpos_d[:cut], "a"), None)])[0]
    rest = run_batched(twin, [(Commands(commands.jpos_d[cut:], "b"), None)], settle_s=0.0,
                       start=[(first.final_state, first.creep)], history=[commands.jpos_d[:cut]])[0]
    joined = np.vstack([first.q_link, rest.q_link])
    # 7.5e-7 rad is what continuing costs with no delay at all (gravity knots move with the cut)
    assert np.abs(joined - whole.q_link).max() < 2e-6
    forgetful = run_batched(twin, [(Commands(commands.jpos_d[cut:], "b"), None)], settle_s=0.0,
                            start=[(first.final_state, first.creep)])[0]
    assert np.abs(np.vstack([first.q_link, forgetful.q_link]) - whole.q_link).max() > 1e-5


def _same_runs(a: list, b: list) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for f in dataclasses.fields(x):
            u, v = getattr(x, f.name), getattr(y, f.name)
            assert (u is None and v is None) or np.array_equal(u, v), f.name
            if isinstance(u, np.ndarray):
                assert u.dtype == v.dtype and u.tobytes() == v.tobytes(), f.name


def test_a_shared_engine_gives_exactly_the_numbers_of_fresh_calls():
    # twin.autonomous chains one call per 50 ms period through one BatchedEngine; the reused model
    # copies (creep in their cables) and MjData must not carry anything from call to call. Creep
    # made 1e4 times faster so the copies' shoulder rest lengths differ between trials and calls.
    base = TwinParams.default()
    params = dataclasses.replace(base, creep=dataclasses.replace(base.creep, rate=tuple(1e4 * np.asarray(base.creep.rate))))
    twin = Twin("500g", params, servo_in_engine=True)
    jobs = [(teleop(0.6, seed=s), inj) for s, inj in ((1, None), (2, Injection("B", "step", 1, 0.05, 0.1)))]
    engine = BatchedEngine(twin, len(jobs), threads=2)
    for shared in (None, engine):
        runs = run_batched(twin, [(Commands(c.jpos_d[:300], "a"), i) for c, i in jobs], threads=2, engine=shared)
        # continued in the other order: each model copy must take its new trial's creep
        cont = run_batched(twin, [(Commands(c.jpos_d[300:], "b"), i) for c, i in jobs[::-1]], threads=2, settle_s=0.0,
                           start=[(r.final_state, r.creep) for r in runs[::-1]],
                           history=[c.jpos_d[:300] for c, _ in jobs[::-1]], engine=shared)
        if shared is None:
            fresh = [*runs, *cont]
    assert fresh[0].creep[0] != 0 and fresh[0].creep[0] != fresh[1].creep[0]  # the shoulder cable creeps
    _same_runs(fresh, [*runs, *cont])
    with pytest.raises(ValueError, match="engine was built for 2 trials"):
        run_batched(twin, [jobs[0]], engine=engine)


@pytest.mark.parametrize("rig", ["public-logs", "legacy"])
def test_each_trial_is_the_same_bits_whatever_the_threads_and_the_trials_beside_it(rig):
    # the engine splits the trials into a group per thread, each stepped and recorded on a thread of
    # its own (issue 21): a trial's run may not depend on the split, the thread or its neighbours
    params = dataclasses.replace(TwinParams.default(), rig=rig)
    twin = Twin("500g", params, servo_in_engine=True)
    m = 0.5 * DEG
    injections = [None, Injection("A", "step", 0, m, 0.3), Injection("B", "ramp", 1, 0.01, 0.2, 0.6),
                  Injection("C-loop", "step", 2, 0.001, 0.4), Injection("C", "step", 0, m, 0.5)]
    trials = [(sweep(0.8, seed=s), inj) for s, inj in enumerate(injections)]
    one = run_batched(twin, trials, threads=1)
    for threads in (2, 3, 8):
        _same_runs(one, run_batched(twin, trials, threads=threads))
    _same_runs(one[3:4], run_batched(twin, trials[3:4], threads=2))
    assert len(BatchedEngine(twin, 5, threads=2).groups) == 2 and len(BatchedEngine(twin, 2, threads=8).groups) == 2


def test_segments_recorded_once_are_the_bits_of_the_runs_recorded_call_by_call():
    # twin.autonomous steps one call per period and records the chain once (record_segments);
    # it must give what recording every call and joining them (concat_runs) gave: the software's
    # velocity and integral restart at each call's start state, the e-stop time on the first clock
    from twin.autonomous import _chunk_commands, concat_runs, shifted
    from twin.replay import record_segments, step_batched

    twin = Twin("500g", TwinParams.default(), servo_in_engine=True)
    path = sweep(0.6, seed=4).jpos_d
    injs = [None, Injection("B", "step", 0, 40.0, 0.45)]  # the second trips the e-stop in a later call
    cuts = [0, 230, 231, 400, 600]  # a one-tick call among them
    engine = BatchedEngine(twin, 2, threads=2, split=False)
    runs, chain, state, hist = [], [], None, None
    for a, b in itertools.pairwise(cuts):
        jobs = [(_chunk_commands(path[a:b], "p"), shifted(i, a / 1000)) for i in injs]
        kwargs = dict(settle_s=0.5 if a == 0 else 0.0, start=state, history=hist)
        runs.append(run_batched(twin, jobs, threads=2, **kwargs))
        chain.extend(step_batched(twin, jobs, threads=2, engine=engine, **kwargs))
        state = [(r.final_state.copy(), r.creep) for r in runs[-1]]
        if b == 400:  # a start state whose velocity steps the encoders back off the last tick's reading
            for st, _ in state:
                st[1 + twin.model.nq + twin.dof_rotor] += 2.0
        hist = [path[max(0, b - 3):b]] * 2
    joined = [concat_runs([r[i] for r in runs], cuts[:-1]) for i in range(2)]
    assert joined[0].estop_s is None and joined[1].estop_s is not None and joined[1].estop_s > 0.45
    _same_runs(joined, record_segments(twin, chain))


def test_the_servo_callback_stays_installed_until_its_last_holder_leaves():
    # MuJoCo's control callback is one per process; threads stepping at once share its installation
    import threading

    import mujoco

    from twin import engine_servo

    before = mujoco.get_mjcb_control()
    inside, leave = threading.Event(), threading.Event()

    def hold_it() -> None:
        with engine_servo.installed():
            inside.set()
            leave.wait(10)

    t = threading.Thread(target=hold_it)
    with engine_servo.installed():  # the first holder, left while the second is still inside
        installed = mujoco.get_mjcb_control()
        t.start()
        inside.wait(10)
    assert installed != before and mujoco.get_mjcb_control() == installed
    leave.set()
    t.join(10)
    assert mujoco.get_mjcb_control() == before


def test_c_loop_on_a_pid_motor_keeps_its_derivative_term_in_both_engines():
    """The C-loop offset's -KD d(dm)/dt goes to the plain motor for PID-plugin servos (the
    plugin's D term sees the actuator velocity only): without it the engines' roll torques
    differ by 0.10 Nm under a 0.2 deg noise injection, with it by 0.0017 Nm."""
    commands = teleop(3.0, seed=2)
    inj = Injection("C-loop", "noise", 3, 0.2 * DEG, 1.0, seed=3)
    ref = run_reference(Twin(), commands, inj)
    bat = run_batched(Twin(servo_in_engine=True), [(commands, inj)])[0]
    assert np.abs(bat.tau_ctrl[:, 3] - ref.tau_ctrl[:, 3]).max() < 0.01


@pytest.mark.parametrize("rig", ["public-logs", "legacy"])
def test_vectorised_control_law_reproduces_the_reference_loop(rig):
    """twin.control.control_torque (the law over many ticks at once) gives the reference loop's
    float law, every motor, from its own states (to 1e-9 and 1e-10 Nm: numpy's products of one row and of many
    differ in the last bits); through the rig's DAC (one tick late on the source's builds) it
    gives the commanded counts and the controller torque as written, to the bit."""
    from twin.control import control_torque, dac_write, software_dac
    from twin.kinematics import gravity_torque
    from twin.transmission import NM_PER_COUNT, joints_to_motors, motors_to_joints, quantise_motor

    base = TwinParams.default()
    twin = Twin("500g", dataclasses.replace(base, gains=dataclasses.replace(base.gains, setpoint_delay=0.001), rig=rig))
    spec = twin.params.rig_spec
    commands = teleop(1.0, seed=3)
    raw = run_reference(twin, commands, Injection("C-loop", "noise", 1, 0.05 * DEG, 0.3, seed=2), settle_s=0.0)
    jpos = motors_to_joints(quantise_motor(raw.q_rotor)) + Injection("C-loop", "noise", 1, 0.05 * DEG, 0.3,
                                                                      seed=2).joint_offsets(raw.time)
    setpoint = np.vstack([commands.jpos_d[:1], commands.jpos_d[:-1]])  # a 1 ms set-point delay
    assert twin.params.gains.setpoint_delay_ticks == 1
    tau = control_torque(twin.params.servo_gains, joints_to_motors(jpos), joints_to_motors(setpoint),
                         spec.gravity_to_capstan(gravity_torque(jpos, g=spec.gravity_g)))
    np.testing.assert_allclose(tau, raw.tau_law, rtol=1e-9, atol=1e-10)  # Nm: 4e-7 of a DAC count
    counts = software_dac(spec, tau)
    np.testing.assert_array_equal(counts, raw.dac_cmd)
    if spec.latency_ticks:
        np.testing.assert_array_equal(np.vstack([np.zeros((1, 7)), counts[:-1]]) * NM_PER_COUNT, raw.tau_ctrl)
    else:
        np.testing.assert_array_equal(dac_write(tau)[1], raw.tau_ctrl)
    with pytest.raises(EStop, match="at tick 3"):
        dac_write(np.vstack([np.zeros((3, 7)), np.full((1, 7), 10.0)]), np.full(7, 10.0))


@pytest.fixture(scope="module")
def torque_runs():
    """A short sweep through the reference loop, through it again with the commands shifted by
    1e-9 rad (physically nothing), and through the batched engine; telemetry of each."""
    from experiments.benchmarks.engine_agreement import PERTURBATION

    commands = sweep(5.0, seed=1)
    shifted = commands.jpos_d.copy()
    shifted[:, :3] += PERTURBATION
    runs = {
        "reference": run_reference(Twin(), commands),
        "perturbed": run_reference(Twin(), Commands(shifted, "perturbed")),
        "batched": run_batched(Twin(servo_in_engine=True), [(commands, None)])[0],
    }
    return {k: telemetry_from_run(r) for k, r in runs.items()}


def test_reference_torque_is_chaotic_tick_by_tick_but_not_in_its_statistics(torque_runs):
    """Why the engines' torques are compared smoothed and by their noise level, not only tick by
    tick: a 1e-9 rad shift of the commands moves encoder transitions by a tick here and there,
    and the raw first-difference velocity turns each into a KD x 1.57 rad/s torque spike, so
    J3's logged torque changes by more than 20 % RMS (J1 by more than 4 %). Its 100 ms mean, its
    noise level and its torque-to-motion R^2 stay put: those are what any engine can be held to."""
    from experiments.benchmarks.engine_agreement import agreement

    a = agreement(torque_runs["reference"], torque_runs["perturbed"], TwinParams.default().log_rate_hz)
    assert a["tau_rel_rms"][2] > 0.2 and a["tau_rel_rms"][0] > 0.04, a
    assert np.all(np.array(a["tau_smooth_rel_rms"]) < 0.035), a
    assert np.all(np.abs(np.array(a["noise_ratio"]) - 1) < 0.03), a
    assert np.all(np.abs(np.array(a["r2_pooled"]) - np.array(a["r2_pooled_reference"])) < 0.05), a


def test_batched_engine_logs_the_reference_torque(torque_runs):
    """Issue 9 item 6 on J1-J3, in the form the reference meets against itself: 100 ms mean
    torque within 5 % RMS, velocity-quantisation noise level within 5 %, torque-to-motion R^2
    within 0.05 (at the twin's log rate, all frame phases), and tick by tick within 5 % or twice
    the reference's own floor, whichever is larger (shipped v5 plant: J1 0.136 against a floor of
    0.078, J2 0.034 against 0.014, J3 0.367 against 0.342; its light effective shoulder rotor
    makes the encoder-transition spikes larger). The
    engine without quantisation in its loop fails all but the
    first (its J3 noise level is 5 % of the reference's, its J3 R^2 0.17 higher at 20 s)."""
    from experiments.benchmarks.engine_agreement import agreement

    rate = TwinParams.default().log_rate_hz
    a = agreement(torque_runs["reference"], torque_runs["batched"], rate)
    floor = agreement(torque_runs["reference"], torque_runs["perturbed"], rate)
    assert np.all(np.array(a["tau_smooth_rel_rms"]) < 0.05), a
    assert np.all(np.abs(np.array(a["noise_ratio"]) - 1) < 0.05), a
    assert np.all(np.abs(np.array(a["r2_pooled"]) - np.array(a["r2_pooled_reference"])) < 0.05), a
    # tick by tick: the 5 % where the reference is steady, twice its own chaos where it is not
    assert np.all(np.array(a["tau_rel_rms"]) < np.maximum(0.05, 2.0 * np.array(floor["tau_rel_rms"]))), (a, floor)
    smooth = run_batched(Twin(servo_in_engine=True, quantised_servo=False), [(sweep(5.0, seed=1), None)])[0]
    b = agreement(torque_runs["reference"], telemetry_from_run(smooth), rate)
    assert np.all(np.abs(np.array(b["noise_ratio"]) - 1) > 0.2), b  # the check has teeth


def test_quantised_servo_without_a_compiler_is_a_clear_error(tmp_path, monkeypatch):
    import twin.engine_servo as engine_servo

    monkeypatch.setattr(engine_servo, "_LIB", None)
    monkeypatch.setenv("RAVEN2_TWIN_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "/bin/false")
    with pytest.raises(engine_servo.ServoBuildError, match="compiling the quantised servo failed"):
        run_batched(Twin(servo_in_engine=True), [(hold(0.1), None)])


def test_knot_interpolation_is_np_interp_bit_for_bit():
    # the batched engine interpolates the gravity knots of all trials in one pass; each column
    # must be the bits np.interp gives (results stay byte-identical to the per-column loop)
    from twin.replay import _interp_knots

    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 6, 50, 51, 1000, 1001):
        jumps = np.sort(rng.choice(n - 1, size=min(3, n - 1), replace=False)) if n > 4 else np.array([], int)
        knots = np.unique(np.r_[np.arange(0, n, 5), n - 1, jumps, jumps + 1])
        values = rng.normal(size=(3, len(knots), 7)) * 10.0 ** rng.uniform(-4, 2, size=(3, 1, 7))
        fast = _interp_knots(n, knots, values)
        for t in range(3):
            slow = np.column_stack([np.interp(np.arange(n), knots, values[t, :, j]) for j in range(7)])
            assert fast[t].tobytes() == slow.tobytes(), n


def test_servo_controls_chunk_by_chunk_are_the_whole_runs_bits():
    # run_batched computes the next chunk's controls while the physics runs the present one
    from twin.replay import _ChunkedGravity, _plan, _servo_controls, _Stacked, gravity_feedforwards

    twin = Twin("500g", TwinParams.default(), servo_in_engine=True)
    trials = [(teleop(1.2, seed=1), None), (sweep(1.2, seed=2), Injection("C-loop", "ramp", 0, DEG, 0.2, 0.8)),
              (sweep(1.2, seed=3), Injection("A", "step", 1, DEG, 0.5))]
    history = [None, np.full((2, 7), 0.3), None]
    plans = [_plan(c, i, 0.5, 1, h) for (c, i), h in zip(trials, history)]
    n = len(plans[0].time)
    gains = twin.params.servo_gains
    gravity = np.stack(gravity_feedforwards([p.setpoint for p in plans], rig=twin.params.rig_spec))
    stacked = _Stacked.of(plans)
    whole = _servo_controls(twin, stacked, gravity, gains)
    for chunk in (1, 7, 500):
        # the gravity knots of the first chunk evaluated first, the others in a second call
        chunked = _ChunkedGravity(stacked.setpoint, twin.params.rig_spec, min(n, chunk))
        parts = np.concatenate([_servo_controls(twin, stacked, chunked.chunk(lo, min(n, lo + chunk)), gains, lo,
                                                min(n, lo + chunk)) for lo in range(0, n, chunk)], axis=1)
        assert parts.tobytes() == whole.tobytes(), chunk


def _forked_run(seed: int) -> float:
    twin = Twin("500g", TwinParams.default(), servo_in_engine=True)
    return float(run_batched(twin, [(sweep(1.6, seed=seed), None)], threads=1)[0].q_link[-1, 0])


def test_a_forked_worker_runs_the_batched_engine_after_its_parent_did():
    # the engine hands multi-chunk rollouts to a rollout thread; a worker forked by the local
    # executors inherits the parent's pool object without its thread and must not wait on it
    import multiprocessing

    parent = _forked_run(4)  # two chunks: the parent's rollout thread exists now
    with multiprocessing.get_context("fork").Pool(1) as pool:
        assert pool.apply_async(_forked_run, (4,)).get(timeout=120) == parent


def test_a_continued_run_keeps_the_c_loop_offsets_rate_over_its_first_tick():
    # A C-loop ramp carried on from an earlier call (a sequential stream's next segment): the D term
    # acts on the rate of the offset the controller sees, and the continued call's first tick has one
    # as the whole run's tick there does. The first call's ticks are the whole run's, so the physics
    # state at the cut is the same bits in both and only the inputs of the law can differ: here the
    # ramp's rate (0.2 rad/s on J1), whose D term the continued call used to drop (0.22 Nm on the
    # shoulder motor, 0.03-0.04 Nm on elbow and insertion through the coupling; twin.replay._Plan.loop_previous).
    # (After the first tick the runs part by the quantised loop's own floor: the continued call's solver
    # starts cold where the whole run's is warm, test_a_continued_run_with_its_history_equals_the_whole_run.)
    twin = Twin("500g", TwinParams.default(), servo_in_engine=True)
    commands = hold(2.0)
    inj = Injection("C-loop", "ramp", 0, 0.2, 0.5, 1.5)
    whole = run_batched(twin, [(commands, inj)])[0]
    cut = 1000
    first = run_batched(twin, [(Commands(commands.jpos_d[:cut], "a"), inj)])[0]
    later = shifted(inj, 1.0)  # on the continued call's clock, as the sequential streams carry it on
    rest = run_batched(twin, [(Commands(commands.jpos_d[cut:], "b"), later)], settle_s=0.0,
                       start=[(first.final_state, first.creep)], history=[commands.jpos_d[:cut]])[0]
    np.testing.assert_array_equal(first.q_rotor, whole.q_rotor[:cut])
    assert abs(whole.tau_law[cut, 0] - whole.tau_law[cut - 1, 0]) < 0.05  # no kick in the whole run: a steady ramp
    # the law at the cut: the whole run's to the last bits of the shifted clock (a DAC count is 3.7e-5 Nm or more)
    np.testing.assert_allclose(rest.tau_law[0], whole.tau_law[cut], rtol=0, atol=1e-9)
    # a noise offset has no value between its draws, and each call draws its own: it still restarts
    noise = shifted(dataclasses.replace(inj, pattern="noise", end=None), 1.0)
    assert _plan_of(Commands(commands.jpos_d[cut:], "b"), noise, commands.jpos_d[:cut]).loop_previous is None
    # an injection on the call's own clock (onset at or after its start) had not begun the tick before
    assert not _plan_of(Commands(commands.jpos_d[cut:], "b"), inj, commands.jpos_d[:cut]).loop_previous.any()
    assert _plan_of(Commands(commands.jpos_d[cut:], "b"), later, commands.jpos_d[:cut]).loop_previous[0] == \
        pytest.approx(0.2 * (cut - 1 - 500) / 1000)


def _plan_of(commands: Commands, injection: Any, history: np.ndarray) -> Any:
    from twin.replay import _plan

    return _plan(commands, injection, 0.0, 0, history)
