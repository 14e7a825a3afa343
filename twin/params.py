"""Parameters of the twin that calibration may change, with the facts' values as defaults.

Everything here is configuration (frozen dataclasses); fitted values live in a small
versioned JSON file that calibration writes and ``TwinParams.load`` reads.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twin.rig import DEFAULT_RIG, Rig, get_rig
from twin.sensor import Sensor, get_sensor, sensor_for
from twin.timebase import TICK, check_log_rate
from twin.transmission import N_JOINTS

# TICK: s, the RAVEN control period (1 kHz); its home is twin.timebase, twin.control and the engines import it here

#: RAVEN gains (facts section 3): capstan Nm per motor rad, Nm s per motor rad, Nm per rad s.
KP_FACTS = (0.30, 0.30, 0.15, 0.09, 0.05, 0.05, 0.05)
KD_FACTS = (0.008, 0.008, 0.012, 0.001, 0.0, 0.0, 0.0)
KI_FACTS = (0.0, 0.0, 0.0, 0.05, 0.05, 0.05, 0.05)


@dataclass(frozen=True)
class ServoGains:
    """Motor-space PID gains of the RAVEN controller, one per motor (capstan Nm per motor rad).

    ``velocity_feedforward`` scales the desired motor velocity in the D term,
    KD * (ff * mvel_d - mvel): 0 is the law stated in the facts (KD * (0 - mvel)); the RAVEN
    source computes KD * (mvel_d - mvel), i.e. 1. Calibration decides which the data support.
    """

    kp: tuple[float, ...] = KP_FACTS
    kd: tuple[float, ...] = KD_FACTS
    ki: tuple[float, ...] = KI_FACTS
    velocity_feedforward: float = 0.0
    #: s from the logged desired pose (the log's jpos_d) to the servo acting on it: 0 when the
    #: log's jpos_d is the servo's set point; a whole number of 1 ms ticks
    setpoint_delay: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "ki"):
            v = getattr(self, name)
            if len(v) != N_JOINTS or not all(np.isfinite(v)) or min(v) < 0:
                raise ValueError(f"ServoGains.{name}: expected {N_JOINTS} finite gains >= 0, got {v}")
        ticks = self.setpoint_delay / TICK
        if not np.isfinite(ticks) or ticks < 0 or abs(ticks - round(ticks)) > 1e-9:
            raise ValueError(f"ServoGains.setpoint_delay: expected a whole number of 1 ms ticks >= 0 s, "
                             f"got {self.setpoint_delay}")

    @property
    def setpoint_delay_ticks(self) -> int:
        """The set-point delay in 1 kHz control ticks."""
        return int(round(self.setpoint_delay / TICK))


#: Load conditions of the public recordings: payload at the tool (kg), and whether the arm
#: holds still (the ``idle`` control recordings).
LOADS: dict[str, tuple[float, bool]] = {"idle": (0.0, True), "unloaded": (0.0, False), "500g": (0.5, False)}


#: N, the tension at which the creep law's ``rate`` is stated (Norton's law with a reference
#: stress): about the shoulder cable's median |tension| on the 500 g sweeps, so a probe's
#: drift stays near its design value for any exponent.
CREEP_REFERENCE_TENSION = 10.0


@dataclass(frozen=True)
class CreepParams:
    """Load-driven cable creep (Norton's power law): each cable's rest length grows at
    ``rate * T_ref * sign(T) * |T / T_ref| ** exponent`` m/s under tension T (N), with
    T_ref = ``CREEP_REFERENCE_TENSION``.

    ``rate`` is in m of rest length per (N s) per cable (shoulder, elbow, insertion, four
    tool cables), the linear law's rate at the reference tension. ``exponent`` 1 is linear
    creep; above 1 high tensions creep disproportionately (the published 500 g drift is 3.9 to
    6.4 times the idle control's, which a linear law on the twin's tensions gives as 2.1).
    The default shoulder rate is a placeholder chosen so that a 500 g session drifts by roughly
    the published 0.8 deg of J1 in six hours; calibration refits rate and exponent.
    """

    rate: tuple[float, ...] = (2.0e-8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    update_period: float = 1.0  #: s between rest-length updates (creep is hours-slow)
    exponent: float = 1.0  #: Norton exponent (dimensionless, >= 1)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.exponent) and 1.0 <= self.exponent <= 5.0):
            raise ValueError(f"creep exponent must lie in [1, 5], got {self.exponent}")

    def elongation_rate(self, tension: np.ndarray) -> np.ndarray:
        """Rest-length growth rate (m/s) per cable under ``tension`` (N), both engines' law."""
        t = np.asarray(tension, float)
        ref = CREEP_REFERENCE_TENSION
        return np.asarray(self.rate) * ref * np.sign(t) * np.abs(t / ref) ** self.exponent


#: rows/s of the public logs' recorder (topic_tools throttle of ravenstate to 100 Hz, facts s.7):
#: the twin's log rate when a parameter file records none.
DEFAULT_LOG_RATE_HZ = 100.0


#: The shipped calibration (written by ``raven2-twin calibrate --write-params``), beside the model.
DEFAULT_PARAMS_PATH = Path(__file__).resolve().parents[1] / "models" / "raven2_params.json"


@dataclass(frozen=True)
class TwinParams:
    """All tunable parameters of the twin (SI units). ``TwinParams()`` holds the facts' values;
    ``TwinParams.default()`` the shipped calibration."""

    timestep: float = 1e-3  #: physics step, s; the 1 kHz control tick is a whole number of them
    gains: ServoGains = field(default_factory=ServoGains)
    creep: CreepParams = field(default_factory=CreepParams)
    cable_stiffness_scale: float = 1.0  #: multiplies every cable stiffness of the MJCF
    cable_damping_scale: float = 1.0  #: multiplies every cable damping of the MJCF
    #: multiplies the Coulomb friction (frictionloss) of J1, J2, J3 and of each one's motor
    friction_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    #: multiplies the viscous damping of the J1, J2, J3 links (MJCF: 0.00505, 0.00245, 0.0053)
    viscous_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    #: plant of the positioning motors (shoulder, elbow, insertion), fitted to the real 1 kHz
    #: recordings (calibration.plantfit); each multiplies the MJCF's value: rotor inertia on the
    #: shaft (armature 1.8972e-6 kg m^2), motor Coulomb friction (frictionloss, on top of
    #: friction_scale) and motor viscous damping, and each positioning cable's stiffness and damping
    #: (on top of the cable_*_scale above)
    rotor_inertia_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    motor_friction_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    motor_viscous_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    cable_stiffness_scales: tuple[float, float, float] = (1.0, 1.0, 1.0)
    cable_damping_scales: tuple[float, float, float] = (1.0, 1.0, 1.0)
    #: capstan Nm per DAC count of the recorded robot's amplifiers over NM_PER_COUNT (facts s.3),
    #: used where recorded DAC counts drive the twin (calibration.realcheck); the closed-loop
    #: engines write torque through NM_PER_COUNT
    dac_gain_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    #: capstan Nm added to each recorded DAC count's torque (an amplifier offset; facts s.8's
    #: affine law has -0.003 Nm), with dac_gain_scale
    dac_offset_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: rows per second of the twin's logs (a log's rate otherwise belongs to the log: twin.timebase).
    #: 100: the recorder that wrote the public logs throttles ravenstate to 100 messages/s and
    #: writes one row per message (facts section 7); calibration may refit it to signatures.
    log_rate_hz: float = DEFAULT_LOG_RATE_HZ
    #: the RAVEN software build the twin's control path and telemetry emulate (twin.rig): the
    #: public logs' by default; calibration on the UIUC recordings runs ``uiuc-2015``
    rig: str = DEFAULT_RIG
    #: the sensor model of the telemetry (twin.sensor: ``exact`` or ``uiuc-2015``, the UIUC build's
    #: fitted float32 sensor); None: the rig's default (twin.sensor.DEFAULT_SENSOR, docs/sensors.md)
    sensor: str | None = None
    #: what calibration found and how (hypothesis, fitted log rate, cost); not used by the physics
    calibration: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        check_log_rate(self.log_rate_hz, "TwinParams.log_rate_hz")
        get_rig(self.rig)  # a clear error for an unknown build
        if self.sensor is not None:
            get_sensor(self.sensor)

    @property
    def rig_spec(self) -> Rig:
        """The ``Rig`` preset this parameter set names."""
        return get_rig(self.rig)

    @property
    def sensor_spec(self) -> Sensor:
        """The telemetry's sensor model: ``sensor`` or the rig's default."""
        return sensor_for(self.rig, self.sensor)

    @property
    def servo_gains(self) -> ServoGains:
        """The gains the rig's software runs: ``gains`` with the jaws' replaced where the build's
        parameter file differs (``Rig.jaw_kp``, ``Rig.jaw_ki``)."""
        rig = self.rig_spec
        kp, ki = list(self.gains.kp), list(self.gains.ki)
        for j in (5, 6):
            kp[j] = kp[j] if rig.jaw_kp is None else rig.jaw_kp
            ki[j] = ki[j] if rig.jaw_ki is None else rig.jaw_ki
        return dataclasses.replace(self.gains, kp=tuple(kp), ki=tuple(ki))

    @property
    def substeps(self) -> int:
        """Physics steps per 1 ms control tick."""
        n = round(TICK / self.timestep)
        if n < 1 or abs(n * self.timestep - TICK) > 1e-12:
            raise ValueError(f"timestep {self.timestep} s must divide the 1 ms control tick")
        return n

    def to_json(self) -> str:
        """Serialise to JSON (with a format version)."""
        return json.dumps({"version": 1, **dataclasses.asdict(self)}, indent=2)

    @classmethod
    def default(cls) -> TwinParams:
        """The shipped calibrated parameters (models/raven2_params.json), or the facts' values
        if that file is absent."""
        return cls.load(DEFAULT_PARAMS_PATH) if DEFAULT_PARAMS_PATH.exists() else cls()

    @classmethod
    def load(cls, path: str | Path) -> TwinParams:
        """Read parameters written by ``to_json``; unknown or missing keys are an error."""
        raw = json.loads(Path(path).read_text())
        if raw.pop("version", None) != 1:
            raise ValueError(f"{path}: expected a twin parameter file with version 1")
        try:
            gains = ServoGains(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.pop("gains").items()})
            creep_raw = raw.pop("creep")
            creep = CreepParams(rate=tuple(creep_raw["rate"]), update_period=creep_raw["update_period"],
                                exponent=float(creep_raw.get("exponent", 1.0)))  # files before it: linear
            rest = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
            if "log_rate_hz" not in rest:  # files before the field kept a fitted rate in their record
                rest["log_rate_hz"] = float(rest.get("calibration", {}).get("log_rate_hz", DEFAULT_LOG_RATE_HZ))
            return cls(gains=gains, creep=creep, **rest)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{path}: bad twin parameter file: {exc}") from exc
