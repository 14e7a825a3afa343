"""train-detectors is a composition of the campaign's stages in one stage store: with a work folder
it leaves the campaign's stage folders there and a rerun resumes them, giving the same files; and
split_sets' empty split is None, not an empty dict."""

from __future__ import annotations

import json
from pathlib import Path

from tiny import TINY

from experiments.campaign.runner import Stages, campaign_stages, split_sets
from experiments.campaign.sessions import twin_sessions
from experiments.records import CampaignKeys
from experiments.stages import StageStore
from experiments.train_detectors import PROVENANCE_FILE, TrainConfig, train_detectors
from twin.params import TwinParams

#: As tests/test_train_detectors.py's tiny run: two 3 s training sessions, one validation session,
#: a 2-epoch 8-unit LSTM and a budget of 2000 alarms/h.
TINY_TRAIN = TrainConfig(train_sessions=2, validation_sessions=1, session_s=3.0, lstm_hidden=8, lstm_max_epochs=2,
                         budget_per_hour=2000.0)
FILES = ("torque_motion.json", "tracking.json", "consistency.json", "thresholds.json")


def test_an_empty_split_is_none():
    assert split_sets([], "test", "observation") is None


def test_the_campaign_stages_are_a_stage_store(tmp_path: Path):
    st = campaign_stages(TINY, tmp_path, twin_sessions(TINY), TwinParams.default())
    assert isinstance(st, StageStore) and isinstance(st, Stages)
    assert st.sessions_root == tmp_path / f"sessions-{st.sessions_key}" and st.root == st.folder("eval", st.eval_key)
    assert Stages.of(tmp_path, st.keys).keys == st.keys == CampaignKeys(st.sessions_key, st.hours_key, st.eval_key)


def test_train_detectors_resumes_the_campaign_stages_from_its_work_folder(tmp_path: Path):
    work = tmp_path / "work"
    first = train_detectors(tmp_path / "a", TINY_TRAIN, work=work, command="test")
    folders = sorted(p.name.split("-")[0] for p in work.iterdir())
    assert folders == ["eval", "hours", "sessions"]
    assert (next(work.glob("hours-*")) / "manifest.json").is_file()
    again = train_detectors(tmp_path / "b", TINY_TRAIN, work=work, command="test")
    assert again["wall_s"]["clean_hours_s"] < 0.5 * first["wall_s"]["clean_hours_s"]  # resumed, not simulated
    for f in FILES:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    a, b = (json.loads((tmp_path / d / PROVENANCE_FILE).read_text()) for d in "ab")
    assert a["thresholds"] == b["thresholds"] and a["clean_hours"] == b["clean_hours"] and a["windows"] == b["windows"]
