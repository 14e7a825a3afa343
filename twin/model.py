"""Build the MuJoCo twin from models/raven2.xml for a load condition and parameter set.

The MJCF is edited through PyMJCF (dm_control.mjcf): payload per load, timestep, cable
scales, and, for batched replay, the in-engine RAVEN servo actuators. ``Twin`` wraps the
compiled model and data with named indices, so callers never juggle addresses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from dm_control import mjcf

from twin.engine_servo import FILTER_STATE
from twin.engine_servo import TAG as SERVO_TAG
from twin.engine_servo import USER_FIELDS as SERVO_USER_FIELDS
from twin.injection import servo_joint_stiffness
from twin.kinematics import HOME
from twin.params import LOADS, TICK, TwinParams
from twin.rig import LEGACY
from twin.transmission import (
    GEARBOX,
    JOINTS,
    MOTOR_ENCODER_CPR,
    MOTORS,
    N_JOINTS,
    NM_PER_COUNT,
    TRANSMISSION,
    joints_to_motors,
)

MODEL_PATH = Path(__file__).resolve().parents[1] / "models" / "raven2.xml"
CABLES: tuple[str, ...] = tuple(f"{j}_cable" for j in JOINTS)
PAYLOAD_RADIUS = 0.006  #: m, the payload sphere of the MJCF
UNCLIPPED = 1e9  #: counts: the callback's clip of a motor the rig never clips


def check_load(load: str) -> tuple[float, bool]:
    """(payload kg, holds still) for a load name, or a clear error."""
    if load not in LOADS:
        raise ValueError(f"unknown load {load!r}: expected one of {', '.join(LOADS)}")
    return LOADS[load]


def build_mjcf(load: str = "unloaded", params: TwinParams | None = None, servo_in_engine: bool = False,
               quantised_servo: bool = True) -> mjcf.RootElement:
    """The twin's MJCF element tree for ``load``, edited from models/raven2.xml. ``quantised_servo``
    (with ``servo_in_engine``): the motors without an integral term get the quantised RAVEN law
    (twin.engine_servo) when the physics takes one step per tick, else an exact-velocity PD."""
    params = params or TwinParams.default()
    payload_kg, _ = check_load(load)
    root = mjcf.from_path(str(MODEL_PATH))
    root.option.timestep = params.timestep
    _ = params.substeps  # validates the timestep
    if payload_kg > 0:
        inertia = 0.4 * payload_kg * PAYLOAD_RADIUS**2
        payload = root.find("body", "payload")
        payload.inertial.mass = payload_kg
        payload.inertial.diaginertia = [inertia] * 3
    for cable in CABLES:
        tendon = root.find("tendon", cable)
        stiffness = tendon.stiffness if tendon.stiffness is not None else tendon.dclass.tendon.stiffness
        damping = tendon.damping if tendon.damping is not None else tendon.dclass.tendon.damping
        tendon.stiffness = float(np.atleast_1d(stiffness)[0]) * params.cable_stiffness_scale
        tendon.damping = float(np.atleast_1d(damping)[0]) * params.cable_damping_scale
    for k in range(3):
        for name in (JOINTS[k], MOTORS[k]):
            joint = root.find("joint", name)
            joint.frictionloss = float(np.ravel(joint.frictionloss)[0]) * params.friction_scale[k]
        link = root.find("joint", JOINTS[k])
        link.damping = float(np.ravel(link.damping)[0]) * params.viscous_scale[k]
        rotor = root.find("joint", MOTORS[k])
        armature = rotor.armature if rotor.armature is not None else rotor.dclass.joint.armature
        rotor.armature = float(np.ravel(armature)[0]) * params.rotor_inertia_scale[k]
        rotor.frictionloss = float(np.ravel(rotor.frictionloss)[0]) * params.motor_friction_scale[k]
        rotor.damping = float(np.ravel(rotor.damping)[0]) * params.motor_viscous_scale[k]
        cable = root.find("tendon", CABLES[k])
        cable.stiffness = float(np.ravel(cable.stiffness)[0]) * params.cable_stiffness_scales[k]
        cable.damping = float(np.ravel(cable.damping)[0]) * params.cable_damping_scales[k]
    if servo_in_engine:
        g = params.servo_gains
        rig = params.rig_spec
        for k, motor in enumerate(MOTORS):
            limited = bool(np.isfinite(rig.clip[k]))
            clip = rig.clip[k] * NM_PER_COUNT[k] if limited else 0.0
            name, n = JOINTS[k], GEARBOX[k]
            callback = quantised_servo and params.substeps == 1
            if g.ki[k] > 0 and not integral_in_callback(params, quantised_servo):
                # MuJoCo's PID plugin: F = kp e + kd de/dt + ki int(e), e = ctrl - l, l = q / N, so
                # ctrl is mpos_d / N and each gain is the RAVEN gain times N.
                instance = root.extension.add("plugin", plugin="mujoco.pid").add("instance", name=f"{name}_pid")
                for key, value in (("kp", g.kp[k] * n), ("ki", g.ki[k] * n), ("kd", g.kd[k] * n)):
                    instance.add("config", key=key, value=f"{value:.12g}")
                root.actuator.add(
                    "plugin", name=f"{name}_servo", joint=motor, plugin="mujoco.pid", instance=f"{name}_pid",
                    actdim=1, gear=[1.0 / n], forcelimited=limited, forcerange=[-clip, clip],
                )
                continue
            if callback:
                # A torque actuator (capstan Nm) driven by twin.engine_servo's C callback, which
                # turns ctrl = KP mpos_d + feed-forward into the RAVEN law on quantised encoders
                # and writes it through the DAC; Twin tags it with its addresses and gains. With
                # the rig's latency its activation holds the torque written one tick earlier, and
                # a filtered rig's estimate lives in six force-free integrator actuators.
                root.size.nuser_actuator = len(SERVO_USER_FIELDS)
                delayed = {"dyntype": "integrator"} if rig.latency_ticks else {}
                root.actuator.add(
                    "general", name=f"{name}_servo", joint=motor, gear=[1.0 / n], gainprm=[1.0],
                    forcelimited=limited, forcerange=[-clip, clip], user=[0.0] * len(SERVO_USER_FIELDS), **delayed,
                )
                if rig.state_filter:
                    for j in range(FILTER_STATE):
                        root.actuator.add("general", name=f"{name}_filter{j}", joint=motor, gainprm=[0.0],
                                          dyntype="integrator", user=[0.0] * len(SERVO_USER_FIELDS))
                if g.ki[k] > 0:  # the integral of the error (motor rad s), and the law's other input (Nm), force-free
                    root.actuator.add("general", name=f"{name}_integral", joint=motor, gainprm=[0.0],
                                      dyntype="integrator", user=[0.0] * len(SERVO_USER_FIELDS))
                    root.actuator.add("general", name=f"{name}_extra", joint=motor, gainprm=[0.0],
                                      user=[0.0] * len(SERVO_USER_FIELDS))
                continue
            # Sub-stepped physics (the controller would have to hold over a tick, which a pure
            # callback cannot): F = KP*ctrl - KP*N*l - KD*N*dl/dt with l = q/N, the RAVEN PD in
            # capstan Nm with exact velocity and no quantisation, ctrl = mpos_d.
            root.actuator.add(
                "general", name=f"{name}_servo", joint=motor, gear=[1.0 / n],
                gainprm=[g.kp[k]], biastype="affine", biasprm=[0.0, -g.kp[k] * n, -g.kd[k] * n],
                forcelimited=limited, forcerange=[-clip, clip],
            )
    if servo_in_engine:
        # batched replay reads positions from the rollout state: sensors it does not read would
        # only cost time (about 6 % of the step), so its compiled variant keeps the force sensors
        for sensor in list(root.sensor.all_children()):
            sensor.remove()
    for act in list(root.find_all("actuator")):
        root.sensor.add("actuatorfrc", name=f"{act.name}_force", actuator=act)
    return root


def integral_in_callback(params: TwinParams, quantised_servo: bool = True) -> bool:
    """Whether the motors with an integral term (the tool) run the RAVEN law in twin.engine_servo's
    C callback (one physics step per tick, the quantised servo, a source build) rather than MuJoCo's
    PID plugin (the legacy rig keeps the plugin, which reproduces the twin before the rigs)."""
    return quantised_servo and params.substeps == 1 and params.rig != LEGACY.name


def compile_mjcf(root: mjcf.RootElement) -> mujoco.MjModel:
    """Compile an element tree to a MjModel."""
    return mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())


@dataclass
class Twin:
    """The compiled twin: model, data and named addresses for one load condition."""

    load: str = "unloaded"
    params: TwinParams = field(default_factory=TwinParams.default)
    servo_in_engine: bool = False
    #: with ``servo_in_engine``: J1-J3's servo runs the RAVEN law on quantised encoders (True, the
    #: engine's default), or is an exact-velocity PD without quantisation (False, the engine
    #: before issue 9 item 6: smooth, so for exact bookkeeping checks and comparisons)
    quantised_servo: bool = True

    def __post_init__(self) -> None:
        self.model = compile_mjcf(build_mjcf(self.load, self.params, self.servo_in_engine, self.quantised_servo))
        self.data = mujoco.MjData(self.model)
        m = self.model
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINTS]
        rid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in MOTORS]
        self.qpos_link = np.array([m.jnt_qposadr[i] for i in jid])
        self.qpos_rotor = np.array([m.jnt_qposadr[i] for i in rid])
        self.dof_link = np.array([m.jnt_dofadr[i] for i in jid])
        self.dof_rotor = np.array([m.jnt_dofadr[i] for i in rid])
        self.act_motor = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{j}_motor") for j in JOINTS])
        self.act_servo = (
            np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{j}_servo") for j in JOINTS])
            if self.servo_in_engine else np.array([], int)
        )
        #: Motors whose in-engine servo is MuJoCo's PID plugin (those with an integral term, on the
        #: legacy rig or sub-stepped physics).
        callback = integral_in_callback(self.params, self.quantised_servo)
        has_ki = np.asarray(self.params.servo_gains.ki) > 0
        self.servo_is_pid = has_ki & (not callback) if self.servo_in_engine else np.zeros(N_JOINTS, bool)
        #: Motors whose in-engine servo is the callback's law with an integral term: its control
        #: input is the set point (motor rad), the rest of its law comes in on ``act_extra``
        self.servo_integral = has_ki & callback if self.servo_in_engine else np.zeros(N_JOINTS, bool)
        #: Motors whose in-engine servo is the quantised RAVEN PD of twin.engine_servo (the others'
        #: have exact velocity); its control input is capstan Nm, not a position.
        self.servo_quantised = (~self.servo_is_pid & (self.params.substeps == 1) & self.quantised_servo) \
            if self.servo_in_engine else np.zeros(N_JOINTS, bool)
        g = self.params.servo_gains
        rig = self.params.rig_spec

        def actuator(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)

        #: per callback servo the act address of its filter's first of six activations (twin.rig), or -1
        self.filter_act = np.full(N_JOINTS, -1)
        #: per callback servo with KI the act address of its integral, or -1
        self.integral_act = np.full(N_JOINTS, -1)
        #: and the actuator whose ctrl carries the rest of its law (feed-forward, C-loop's -KD d(dm)/dt), or -1
        self.act_extra = np.full(N_JOINTS, -1)
        filter_ctrl, integral_ctrl = np.full(N_JOINTS, -1), np.full(N_JOINTS, -1)
        for k in np.flatnonzero(self.servo_quantised):
            if rig.state_filter:
                filter_ctrl[k] = actuator(f"{JOINTS[k]}_filter0")
                self.filter_act[k] = m.actuator_actadr[filter_ctrl[k]]
            if self.servo_integral[k]:
                integral_ctrl[k] = actuator(f"{JOINTS[k]}_integral")
                self.integral_act[k] = m.actuator_actadr[integral_ctrl[k]]
                self.act_extra[k] = actuator(f"{JOINTS[k]}_extra")
            fields = {"tag": SERVO_TAG, "qpos_adr": float(self.qpos_rotor[k]), "kp": g.kp[k], "kd": g.kd[k],
                      "step": 2 * np.pi / MOTOR_ENCODER_CPR, "nm_per_count": NM_PER_COUNT[k],
                      "clip_counts": float(min(rig.clip[k], UNCLIPPED)), "h": TICK, "latency": float(rig.latency_ticks),
                      "truncate": float(rig.dac_rounding == "truncate"),
                      "filter_act": float(self.filter_act[k]), "filter_ctrl": float(filter_ctrl[k]), "ki": g.ki[k],
                      "integral_act": float(self.integral_act[k]), "integral_ctrl": float(integral_ctrl[k]),
                      "extra_ctrl": float(self.act_extra[k])}
            m.actuator_user[self.act_servo[k]] = [fields[f] for f in SERVO_USER_FIELDS]
        self.tendon = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, c) for c in CABLES])
        self.tip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
        self.springlength0 = m.tendon_lengthspring[self.tendon].copy()
        self.holds_still = check_load(self.load)[1]
        self.nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)

    @property
    def substeps(self) -> int:
        """Physics steps per 1 ms control tick."""
        return self.params.substeps

    def set_pose(self, q: np.ndarray = HOME) -> None:
        """Put links at q (7,) at rest, rotors where the rigid coupling puts them."""
        q = np.asarray(q, float)
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            raise ValueError(f"pose must be {N_JOINTS} finite joint values, got {q}")
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.qpos_link] = q
        self.data.qpos[self.qpos_rotor] = joints_to_motors(q)
        mujoco.mj_forward(self.model, self.data)

    def set_creep(self, shift: np.ndarray) -> None:
        """Shift each cable's rest length (dead band) by ``shift`` (7,) metres."""
        self.model.tendon_lengthspring[self.tendon] = self.springlength0 + np.asarray(shift)[:, None]

    def get_state(self) -> np.ndarray:
        """Full physics state (time, qpos, qvel, act, ...) as a flat array."""
        out = np.empty(self.nstate)
        mujoco.mj_getState(self.model, self.data, out, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        return out

    def friction_band(self, joint: int) -> float:
        """Joint rad (or m): how far Coulomb friction lets the servo leave joint ``joint`` from its
        static equilibrium, quasi-statically: the friction the motor must overcome, as capstan
        torque (the rotor's frictionloss x the gearbox, the link's x the gearbox / the transmission),
        over the servo's static stiffness (twin.injection.servo_joint_stiffness, rigid cables). Two
        runs from the same state can part by up to twice it under any perturbation, however small."""
        m = self.model
        rotor = m.dof_frictionloss[self.dof_rotor[joint]]
        link = m.dof_frictionloss[m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, JOINTS[joint])]]
        capstan = rotor * GEARBOX[joint] + link * GEARBOX[joint] / TRANSMISSION[joint]
        return float(capstan / servo_joint_stiffness(joint, self.params.servo_gains))

    def link_positions(self) -> np.ndarray:
        """True link positions (7,), rad or m."""
        return self.data.qpos[self.qpos_link].copy()

    def rotor_positions(self) -> np.ndarray:
        """True rotor shaft angles (7,), rad."""
        return self.data.qpos[self.qpos_rotor].copy()
