"""What a viewer of a comparison recording sees (issue 25 item 1), read back from the .rrd with
the rerun SDK's reader: thresholds that stand out on the dark theme, no legend over the data,
score panels that say what the score is, alarms on the score and in 3-D, a camera that frames the
whole arm and every tip path, and a text panel that says what each run is."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from experiments.recording import (
    CAMERA_FOV_DEG,
    CLEAN_COLOR,
    DESCRIPTION_ENTITY,
    RUN_COLORS,
    THRESHOLD_COLOR,
    in_view,
    record_comparison,
)
from twin.commands import uiuc_teleop
from twin.injection import Injection
from twin.trial import run_trials

DETECTORS = ("torque_motion", "lstm")
TITLES = {"torque_motion": "torque-to-motion residual, clean-training SDs", "lstm": "LSTM logit (log-odds)"}
THRESHOLDS = {"torque_motion": 3.0, "lstm": 0.2}


def _rgba(packed: int) -> tuple[int, int, int, int]:
    return tuple(int(packed) >> s & 0xFF for s in (24, 16, 8, 0))  # type: ignore[return-value]


def _luminance(rgb: tuple[int, ...]) -> float:
    r, g, b = rgb[:3]
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def _static(chunks: list, entity: str) -> dict:
    out: dict = {}
    for c in chunks:
        if c.entity_path == entity and c.is_static:
            out.update({k: v for k, v in c.to_record_batch().to_pydict().items() if k != "rerun.controls.RowId"})
    return out


@pytest.fixture(scope="module")
def rrd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cmd = uiuc_teleop(3.0, 10.0)
    inj = Injection("C-loop", "step", 0, np.radians(1.0), 1.0)
    clean, att = run_trials(cmd, [None, inj], load="500g", threads=1)
    t = np.array([1.5, 3.0])
    scores = {"clean": {"torque_motion": (t, np.array([1.0, 1.2])), "lstm": (t, np.array([-0.1, 0.0]))},
              "C-loop step": {"torque_motion": (t, np.array([1.1, 9.0])), "lstm": (t, np.array([0.0, 0.1]))}}
    alarms = {"clean": {"torque_motion": np.zeros(0), "lstm": np.zeros(0)},
              "C-loop step": {"torque_motion": np.array([3.0]), "lstm": np.zeros(0)}}
    path = tmp_path_factory.mktemp("view") / "comparison.rrd"
    return record_comparison(path, clean, {"C-loop step": att}, scores=scores, thresholds=THRESHOLDS, alarms=alarms,
                             titles=TITLES, description="Two runs of **3 s**, starting 10 s into the recording.",
                             run_descriptions={"clean": "no injection", "C-loop step": "a 1 deg step fed back"})


@pytest.fixture(scope="module")
def chunks(rrd: Path) -> list:
    return list(RrdReader(rrd).stream().to_chunks())


@pytest.fixture(scope="module")
def blueprint(rrd: Path) -> dict[str, dict]:
    reader = RrdReader(rrd)
    (store,) = reader.blueprints()
    out: dict[str, dict] = {}
    for c in reader.stream(store=store).to_chunks():
        out.setdefault(c.entity_path, {}).update(c.to_record_batch().to_pydict())
    return out


def _views(blueprint: dict[str, dict], kind: str) -> dict[str, dict]:
    return {e: d for e, d in blueprint.items() if d.get("ViewBlueprint:class_identifier", [[None]])[-1][0] == kind}


def test_the_threshold_is_bright_wide_and_no_runs_colour(chunks: list) -> None:
    for det in DETECTORS:
        style = _static(chunks, f"/plots/scores/{det}/threshold")
        (packed,) = style["SeriesLines:colors"][0]
        rgba = _rgba(packed)
        assert rgba[:3] == THRESHOLD_COLOR and _luminance(rgba) > 200  # Rerun's background is near black
        assert rgba[:3] not in {CLEAN_COLOR, *RUN_COLORS}
        score = _static(chunks, f"/plots/scores/{det}/clean")
        assert style["SeriesLines:widths"][0][0] > score["SeriesLines:widths"][0][0]
    for color in (CLEAN_COLOR, *RUN_COLORS):
        assert _luminance(color) > 60, f"run colour {color} is too dark for the dark theme"


def test_no_legend_covers_a_plot_and_each_score_panel_says_what_it_plots(blueprint: dict[str, dict]) -> None:
    series = _views(blueprint, "TimeSeries")
    assert len(series) == 2 + len(DETECTORS)
    for entity, view in series.items():
        assert blueprint[f"{entity}/PlotLegend"]["PlotLegend:visible"] == [[False]]
        origin = view["ViewBlueprint:space_origin"][0][0]
        name = view["ViewBlueprint:display_name"][0][0]
        if origin.startswith("plots/scores/"):
            det = origin.rsplit("/", 1)[1]
            assert TITLES[det] in name and f"threshold {THRESHOLDS[det]:.4g}" in name
        else:
            assert name.endswith(", mm")


def test_the_text_panel_says_what_each_run_is_and_gives_the_colour_key(chunks: list, blueprint: dict) -> None:
    assert any(v["ViewBlueprint:space_origin"][0][0] == DESCRIPTION_ENTITY for v in _views(blueprint, "TextDocument").values())
    doc = _static(chunks, f"/{DESCRIPTION_ENTITY}")
    text = doc["TextDocument:text"][0][0]
    assert doc["TextDocument:media_type"][0][0] == "text/markdown"
    assert "starting 10 s into the recording" in text
    assert "green: **clean**: no injection" in text and "red: **C-loop step**: a 1 deg step fed back" in text
    assert "White horizontal line" in text and "Diamonds" in text and "Spheres" in text


def test_alarms_are_marked_on_the_score_and_in_3d(chunks: list) -> None:
    style = _static(chunks, "/plots/scores/torque_motion/alarms_C-loop\\ step")
    assert style["SeriesPoints:marker_sizes"][0][0] >= 5
    rows = [c.to_record_batch().to_pydict() for c in chunks
            if c.entity_path == "/plots/scores/torque_motion/alarms_C-loop\\ step" and not c.is_static]
    assert [v for r in rows for v in r["Scalars:scalars"]] == [[9.0]]
    marks = [c.to_record_batch().to_pydict() for c in chunks if c.entity_path == "/world/C-loop\\ step/alarms"
             and not c.is_static]
    assert marks and [lb for r in marks for lb in r["Points3D:labels"]] == [["torque_motion alarm"]]
    assert not any(c.entity_path == "/world/clean/alarms" for c in chunks)


def test_the_camera_frames_the_whole_arm_and_every_tip_path(chunks: list, blueprint: dict) -> None:
    (view,) = _views(blueprint, "3D")
    eye = blueprint[f"{view}/EyeControls3D"]
    position, target, up = (np.asarray(eye[f"EyeControls3D:{k}"][0][0]) for k in ("position", "look_target", "eye_up"))
    assert np.allclose(up, (1, 0, 0))  # frame 0 is x up
    points = []
    for c in chunks:
        if c.entity_path.endswith(("/skeleton", "/tip_path")):
            d = c.to_record_batch().to_pydict()
            for strips in d.get("LineStrips3D:strips", []):
                for strip in strips or []:
                    points += list(strip)
    points = np.asarray(points, float)
    assert len(points) > 100
    assert in_view(points, position, target, up, CAMERA_FOV_DEG).all()
    assert not in_view(points, position, target, up, CAMERA_FOV_DEG / 8).all()  # and it is not a speck
