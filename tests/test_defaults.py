"""The defaults hold together: ``simulate`` with no options, read back by ``identify``, has the
published signatures the README says the grounded twin reaches (a small budget of the path
``python -m experiments.defaults_check`` runs on five full sessions)."""

import pytest

from calibration.fit import RATE_TARGETS
from experiments.defaults_check import FIRST_SEED, run_defaults
from twin.params import TwinParams

#: The signatures the README claims the shipped defaults reach (README, "Do the defaults hold
#: together?"): (name, joint). The others are reported there as not reached, with numbers.
CLAIMED = (("lead_frames", 1), ("lead_frames", 2), ("dc_gain", 1), ("dc_gain", 2), ("dc_gain", 3),
           ("torque_motion_r2", 1), ("torque_motion_r2", 2), ("torque_motion_r2", 3))


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    # one fresh default session (simulate with no options but the seed): what a user runs
    return run_defaults([FIRST_SEED + 99], work=tmp_path_factory.mktemp("defaults"))


def test_the_log_carries_the_twins_own_rate_and_every_joint_is_identified(small_run):
    assert small_run["rates_read_hz"][0] == pytest.approx(TwinParams.default().log_rate_hz, rel=1e-3)
    for status in small_run["status"].values():
        assert not any("not identifiable" in (s or "") for s in status)


@pytest.mark.parametrize(("name", "joint"), CLAIMED)
def test_claimed_signatures_are_within_tolerance(small_run, name, joint):
    row = next(r for r in small_run["table"] if (r["signature"], r["joint"]) == (name, joint))
    target = next(s for s in RATE_TARGETS if (s.name, s.joint) == (name, joint))
    assert row["mean"] is not None and abs(row["mean"] - target.target) <= target.tolerance, row
