"""Readers of the real RAVEN II recordings: units, the facts' transmission on real data, errors."""

from __future__ import annotations

import numpy as np
import pytest

from twin import realdata
from twin.transmission import NM_PER_COUNT, TRANSMISSION


def test_units_are_si():
    dac = realdata.read_dac()
    raw = np.loadtxt(realdata.DATA_DIR / realdata.DAC_FILE, max_rows=3)
    assert dac.mpos[0] == pytest.approx(np.radians(raw[0, :3]))
    assert dac.mvel.shape == (10000, 3) and dac.dac.dtype.kind == "i"
    assert dac.time[1] - dac.time[0] == pytest.approx(1e-3)
    joints = realdata.read_joint123()
    # insertion is published as m x 57.2958: the reader gives metres (home 0.40 m)
    assert 0.3 < joints.jpos[0, 2] < 0.45
    assert np.degrees(joints.jpos[0, 0]) == pytest.approx(29.960516)
    servo = realdata.read_servo()
    assert servo.mpos_d[0] == pytest.approx(np.radians(4071.52417))


def test_transmission_ratio_on_test_joint123():
    """The facts' coupling maps the recorded joints onto the recorded motors (float32 digits)."""
    rec = realdata.read_joint123()
    ratio = np.polyfit(rec.jpos[:, 0], rec.mpos[:, 0], 1)[0]
    assert ratio == pytest.approx(TRANSMISSION[0], abs=0.02)
    m = realdata.positioning_joints_to_motors(rec.jpos)
    assert np.degrees(np.abs(m - rec.mpos).max(axis=0)).max() < 0.3  # motor deg; 4000 cpr is 0.09
    q = realdata.motors_to_positioning_joints(rec.mpos)
    assert np.degrees(np.abs(q - rec.jpos)[:, :2].max()) < 0.005
    assert np.abs(q - rec.jpos)[:, 2].max() < 5e-6  # m


def test_dac_torque_sign_and_gain():
    """test_joint123's tau against the DAC column: the named sign and the facts' Nm per count."""
    tau = realdata.read_joint123().tau
    dac = realdata.read_dac().dac
    for k in range(3):
        slope = np.polyfit(dac[:, k], tau[:, k], 1)[0]
        assert slope == pytest.approx(realdata.DAC_TORQUE_SIGN * NM_PER_COUNT[k], rel=0.005)


def test_li_output_units():
    li = realdata.read_li()
    dac = realdata.read_dac()
    assert li.mpos[0] == pytest.approx(dac.mpos[0], abs=1e-3)  # rad, starts where the robot does
    # mvel is d(mpos)/dt in the file's own convention
    assert np.corrcoef(np.gradient(li.mpos[:, 0], 1e-3), li.mvel[:, 0])[0, 1] > 0.999


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_wrong_column_count_names_file_and_row(tmp_path):
    lines = (realdata.DATA_DIR / realdata.DAC_FILE).read_text().splitlines()[:20]
    lines[6] = " ".join(lines[6].split()[:8])
    p = _write(tmp_path, "dac.txt", "\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"dac\.txt: row 7: 8 columns, expected 9"):
        realdata.read_dac(p)


def test_other_layout_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"test_joint123\.csv: row 1: header .* not this recording's layout"):
        realdata.read_servo(realdata.DATA_DIR / realdata.JOINT_FILE)
    with pytest.raises(ValueError, match=r"mpos_desired_mpos\.csv: row 1: 1 columns, expected 9"):
        realdata.read_dac(realdata.DATA_DIR / realdata.SERVO_FILE)
    text = "mpos_d0,mpos0,diff\n1.0,2.0,1.0\n1.0,3.0,1.0\n"
    with pytest.raises(ValueError, match=r"s\.csv: row 3, column 3 \(diff\)"):
        realdata.read_servo(_write(tmp_path, "s.csv", text))


def test_not_a_number_names_row_and_column(tmp_path):
    text = "mpos_d0,mpos0,diff\n1.0,2.0,1.0\n1.0,x,-1\n"
    with pytest.raises(ValueError, match=r"row 3, column 2 \(mpos0\): 'x' is not a number"):
        realdata.read_servo(_write(tmp_path, "s.csv", text))


def test_no_motion_is_refused(tmp_path):
    row = "4080.5 11501.8 51559.7 0.0 0.0 0.0 -20 2 0\n"
    with pytest.raises(ValueError, match=r"still\.txt: rows 1-50: no motion"):
        realdata.read_dac(_write(tmp_path, "still.txt", row * 50))
