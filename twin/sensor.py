"""What the RAVEN software reports of its motor encoders: the sensor model behind mpos, jpos, mvel, jvel.

``telemetry_from_run`` turns a run's motor angles into the log's sensed columns through one
``Sensor`` (named by ``TwinParams.sensor``, or the rig's default, ``DEFAULT_SENSOR``):

- ``exact``: the twin before this module. mpos is the software's angle as the twin computes it in
  float64 (the 4000-cpr encoder angle, low-passed on a filtered rig), jpos the twin's inverse
  coupling of it, mvel its 1 ms difference, jvel the inverse coupling of mvel.
- ``uiuc-2015``: what ``data/uiuc_raven2_sim/`` shows the UIUC build doing, fitted by
  ``python -m experiments.cli.sensorfit --json results/sensor_fit.json`` on the first half of each
  recording and checked on the second (docs/sensors.md):
  the encoder angle is ``float(2 pi / 4000) * (count - offset)`` with the offset on the count grid
  (the data: 0.000 mod 1/8 count); the state-estimate low-pass runs in 32-bit float in the
  source's direct form (``state_estimate.cpp``: its float32 rounding is what decorrelates the
  filtered angle's 500 Hz comb on the elbow and insertion motors); jpos is the software's forward
  cable coupling (``fwd_cable_coupling.cpp``: th1 = m1 / tr1, th2 = m2 / tr2 - c01 th1,
  d4 = m4 / tr4 - c02 th1 - c12 th2) in float32 with the constants the recording fits (tr1 136.196
  where the twin's physics has 136.20: that alone is the 0.05-count SD of jpos minus the twin's
  coupling of mpos); jvel is each motor's mvel / tr, without the coupling terms (the source's
  th2_dot = m2_dot / tr2); every logged value is a float32 in the log's degrees (the recordings'
  mpos values are exact float32 degrees). Deterministic: no random element.

The tool joints (no recording holds a tool motor) keep the twin's coupling, evaluated on the
float32 angles and rounded to float32. The controller keeps reading the float64 angle (docs/sensors.md
says why and what that leaves out).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.rig import LPF_A, LPF_B, Rig
from twin.timebase import TICK
from twin.transmission import MOTOR_ENCODER_CPR, TRANSMISSION, motors_to_joints, quantise_motor

#: rad per encoder count (float64, the twin's)
STEP = 2 * np.pi / MOTOR_ENCODER_CPR
_F = np.float32
_DEG = 180.0 / np.pi


@dataclass(frozen=True)
class Sensor:
    """One model of the software's sensed columns (module docstring).

    ``float32``: the software's float arithmetic (encoder angle, low-pass, coupling, velocity)
    and the log's float32 degrees; off: the twin's float64. ``encoder_offset_counts``: the
    fractional part of the homing offset (counts; the reported angle sits on the grid shifted by
    it). ``coupling``: the software's (tr1, tr2, tr4, c01, c02, c12) of the positioning joints
    (rad per rad, rad per m, and the three cable couplings), None: the twin's coupling.
    ``jvel_diagonal``: jvel of J1-J3 is each motor's mvel / tr (the source), else the inverse
    coupling of mvel. ``source``: where the values come from.
    """

    name: str
    float32: bool = False
    encoder_offset_counts: float = 0.0
    coupling: tuple[float, float, float, float, float, float] | None = None
    jvel_diagonal: bool = False
    source: str = ""

    def __post_init__(self) -> None:
        if not self.float32 and not self.exact:
            raise ValueError(f"sensor {self.name}: an encoder offset, the software's coupling or diagonal jvel are "
                             "modelled with the software's float32 arithmetic (float32=True)")
        if self.coupling is not None and (len(self.coupling) != 6 or min(self.coupling) <= 0):
            raise ValueError(f"sensor {self.name}: coupling needs (tr1, tr2, tr4, c01, c02, c12) > 0, got {self.coupling}")

    @property
    def exact(self) -> bool:
        """True for the twin's float64 sensor with nothing added (today's telemetry bit for bit)."""
        return not self.float32 and self.encoder_offset_counts == 0.0 and self.coupling is None and not self.jvel_diagonal


EXACT = Sensor(name="exact", source="the twin before issue 20: float64 angles, the twin's coupling")
#: Fitted by calibration.sensorfit on rows 1-5000 of test_joint123.csv (coupling) and
#: dac_mvel_mpos.txt (offset, filter); checked on rows 5001-10000 (results/sensor_fit.json)
UIUC_2015_SENSOR = Sensor(
    name="uiuc-2015",
    float32=True,
    encoder_offset_counts=0.0,
    coupling=(136.19626, 121.52207, 2158.5903, 0.14545, 0.0077974, 0.0080774),
    jvel_diagonal=True,
    source="data/uiuc_raven2_sim first halves (calibration.sensorfit, results/sensor_fit.json); "
           "the forms from fwd_cable_coupling.cpp and state_estimate.cpp",
)
SENSORS: dict[str, Sensor] = {s.name: s for s in (EXACT, UIUC_2015_SENSOR)}
#: The sensor each rig logs through when the parameters name none. The fitted sensor is the
#: software's own sensing, not the UIUC rig's: its float32 arithmetic (facts section 9) and its
#: coupling constants (tr1 136.196 is the source's 12.25 x 63.095 / 5.675, where the facts round to
#: 136.20) are common to both builds; only the state-estimate filter is the UIUC build's, and
#: ``read`` applies it only on a rig that has it. So the public build logs through it too (issue 20
#: item 5: the campaigns' clean telemetry); the legacy twin keeps the exact sensor, bit for bit.
DEFAULT_SENSOR: dict[str, str] = {"uiuc-2015": "uiuc-2015", "public-logs": "uiuc-2015", "legacy": "exact"}


def get_sensor(name: str) -> Sensor:
    """The sensor called ``name``, or a clear error listing them."""
    try:
        return SENSORS[name]
    except KeyError:
        raise ValueError(f"unknown sensor {name!r}: expected one of {', '.join(SENSORS)}") from None


def sensor_for(rig: str, sensor: str | None = None) -> Sensor:
    """``sensor`` if named, else the rig's default (``DEFAULT_SENSOR``; exact for an unknown rig)."""
    return get_sensor(sensor if sensor is not None else DEFAULT_SENSOR.get(rig, EXACT.name))


@dataclass(frozen=True)
class Reading:
    """The sensed columns of n ticks (n, 7): mpos rad, jpos rad (m), mvel rad/s, jvel rad/s (m/s)."""

    mpos: np.ndarray
    jpos: np.ndarray
    mvel: np.ndarray
    jvel: np.ndarray


def lowpass_float32(raw: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The state-estimate low-pass in float32 in the source's direct form (twin.rig.lowpass_step's
    order), rad (n, k) -> float32 (n, k). ``start`` (>= 3, k): the filtered angles of the first
    three ticks (float64 history), from which the recursion continues."""
    x = raw.astype(_F)
    y = np.empty_like(x)
    y[:3] = start[:3].astype(_F)
    b0, b1, b2, b3 = (_F(v) for v in LPF_B)
    a1, a2, a3 = (_F(v) for v in LPF_A)
    for n in range(3, len(x)):
        y[n] = b0 * x[n] + b1 * x[n - 1] + b2 * x[n - 2] + b3 * x[n - 3] + a1 * y[n - 1] + a2 * y[n - 2] + a3 * y[n - 3]
    return y


def logged(x32: np.ndarray) -> np.ndarray:
    """A float32 value in rad (or m) as the log publishes it: a float32 in degrees (m x 57.2958 for
    the insertion), returned in rad (float64) so that its degrees are that float32."""
    return (np.asarray(x32, _F) * _F(_DEG)).astype(_F).astype(float) / _DEG


def software_coupling32(m32: np.ndarray, coupling: tuple[float, ...] | None) -> np.ndarray:
    """Joints (n, 7) float32 from float32 motor angles (n, 7): the source's forward coupling with
    ``coupling`` = (tr1, tr2, tr4, c01, c02, c12) on J1-J3; the twin's coupling on the tool (and on
    J1-J3 when None), evaluated in float64 and rounded."""
    q = motors_to_joints(m32.astype(float)).astype(_F)
    if coupling is not None:
        tr1, tr2, tr4, c01, c02, c12 = (_F(v) for v in coupling)
        th1 = (_F(1) / tr1) * m32[:, 0]
        th2 = (_F(1) / tr2) * m32[:, 1] - c01 * th1
        q[:, 0], q[:, 1] = th1, th2
        q[:, 2] = (_F(1) / tr4) * m32[:, 2] - c02 * th1 - c12 * th2
    return q


def software_joints(m: np.ndarray, coupling: tuple[float, ...] | None) -> np.ndarray:
    """Joints (n, 7) from motor angles (n, 7), rad: the source's forward coupling with ``coupling``
    = (tr1, tr2, tr4, c01, c02, c12) on J1-J3 in float64 (``software_coupling32``'s form), the twin's
    coupling on the tool (and on J1-J3 when None). Linear in ``m``, so it also maps motor offsets
    and velocities (without ``jvel_diagonal``)."""
    m = np.asarray(m, float)
    q = motors_to_joints(m)
    if coupling is not None:
        tr1, tr2, tr4, c01, c02, c12 = coupling
        th1 = m[..., 0] / tr1
        th2 = m[..., 1] / tr2 - c01 * th1
        q[..., 0], q[..., 1] = th1, th2
        q[..., 2] = m[..., 2] / tr4 - c02 * th1 - c12 * th2
    return q


def log_coupling(mpos: np.ndarray, jpos: np.ndarray) -> tuple[float, ...] | None:
    """The coupling a log's jpos was computed with from its mpos, as an attacker who edits every
    copy consistently takes it: None (the twin's) where jpos is exactly the twin's coupling of
    mpos (the exact sensor), else the RAVEN software's constants (``UIUC_2015_SENSOR.coupling``:
    the software's sensing, on either build)."""
    return None if np.array_equal(jpos, motors_to_joints(mpos)) else UIUC_2015_SENSOR.coupling


def read(sensor: Sensor, rig: Rig, q_rotor: np.ndarray, mpos_sw: np.ndarray, q_before: np.ndarray | None = None) -> Reading:
    """The sensed columns of a run: ``q_rotor`` the true rotor angles (n, 7) rad, ``mpos_sw`` the
    angle the twin's software computed (float64, the rig's filter applied). ``q_before`` (7,): the
    rotor angles at the tick before the first (twin.replay.RawRun.q_rotor_before), whose encoder
    reading the first velocity differences, as the controller's did; None, or a filtered rig (its
    velocity starts from the filter's rest): the first velocity is zero."""
    if q_before is not None and not rig.state_filter:
        q0 = np.asarray(q_before, float)[None]
        r = read(sensor, rig, np.vstack([q0, q_rotor]), np.vstack([quantise_motor(q0), mpos_sw]))
        return Reading(*(a[1:] for a in (r.mpos, r.jpos, r.mvel, r.jvel)))
    mpos_sw = np.asarray(mpos_sw, float)
    if sensor.exact:
        mvel = np.vstack([np.zeros((1, 7)), np.diff(mpos_sw, axis=0) / TICK])
        return Reading(mpos_sw.copy(), motors_to_joints(mpos_sw), mvel, motors_to_joints(mvel))
    off = sensor.encoder_offset_counts
    counts = np.round(np.asarray(q_rotor, float) / STEP + off) - off
    m = (_F(STEP) * counts.astype(_F)).astype(_F)
    if rig.state_filter and len(m) > 3:
        m = lowpass_float32(m, mpos_sw + off * STEP)
    mvel = np.vstack([np.zeros((1, 7), _F), ((m[1:] - m[:-1]) / _F(TICK)).astype(_F)])
    jpos = software_coupling32(m, sensor.coupling)
    jvel = software_coupling32(mvel, None)
    if sensor.jvel_diagonal:
        tr = np.asarray(sensor.coupling[:3] if sensor.coupling else TRANSMISSION[:3], _F)
        jvel[:, :3] = (mvel[:, :3] * (_F(1) / tr)).astype(_F)
    return Reading(logged(m), logged(jpos), logged(mvel), logged(jvel))

__all__ = ["DEFAULT_SENSOR", "EXACT", "SENSORS", "STEP", "UIUC_2015_SENSOR", "Reading", "Sensor", "get_sensor",
           "log_coupling", "logged", "lowpass_float32", "read", "sensor_for", "software_coupling32", "software_joints"]
