"""Train the shipped window detectors and set their alarm thresholds on clean twin telemetry.

What it does, in order (each stage is the campaign's own, experiments.campaign.runner: ``sessions_stage``,
``fit_stage``, ``hours_stage`` and ``hour_budgets`` in one stage store, ``campaign_stages``):

1. **Sessions.** Benign twin sessions of the campaign's generators (teleop, sweep) and loads
   (unloaded, 500 g) at the twin's parameters and row rate (``TwinParams.log_rate_hz``), split BY
   SESSION into train and validation (experiments.campaign.sessions.twin_sessions and
   simulate_session): clean windows every 5 frames, and on every scored window injected
   windows of random point (the campaign's points), pattern (step, ramp, noise) and log-uniform
   magnitude, as the campaign trains.
2. **Fit.** torque_motion, tracking, the consistency and control-law checks and the predictive detector on the clean training
   windows (predictive with early stopping on the validation sessions' clean windows), the LSTM on clean and
   injected training windows with early stopping on the validation sessions
   (detectors.registry: each detector's own ``fit``); the full-rate detectors (detectors.full_rate) beside
   them: the jerk statistics' scale from the real teleoperated run at the twin's row rate, the row
   control-law check the fitted control-law check's law on every row (``DetectorSpec.fit_rows``).
3. **Thresholds.** Two clean-hours splits of long clean sessions (experiments.campaign.hours),
   on different lanes with different seeds: the threshold at the alarm budget (alarms per
   procedure hour; a per-decision false-positive rate of budget / decisions_per_hour(rate),
   twin.timebase) is set on the ``calibration`` lanes and the realised false-alarm rate measured
   on the ``measurement`` lanes, with its Clopper-Pearson and cluster-bootstrap intervals
   (detectors.evaluation.alarm_budget). Each split is sized so that it expects at least
   detectors.evaluation.MIN_EXPECTED_EXCEEDANCES exceedances at the budget (the rule holds on
   both sides): budget x hours exceedances, so hours = margin x 10 / budget.
4. **Files.** Each detector's own ``save`` (``lstm.pt``, ``torque_motion.json``,
   ``tracking.json``, ``consistency.json``, ``control_law.json``, ``predictive.pt``, ``command_jerk.json``,
   ``response_jerk.json``, ``control_law_rows.json``), ``thresholds.json`` in
   experiments.monitor's format, and
   ``provenance.json`` (command, git commit, twin parameter hash, seeds, time base, budgets set
   and measured, wall time).

Deterministic for a given seed: the simulation is, and the LSTM trains on one thread with its seed
(``max_seconds`` is the one option that makes it depend on the machine's speed; it is off unless given).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from detectors.evaluation import MIN_EXPECTED_EXCEEDANCES, AlarmBudget
from detectors.registry import FULL_RATE_DETECTORS, SHIPPED_DETECTORS
from detectors.registry import spec as detector_spec
from detectors.windows import concat
from experiments.campaign.config import LSTM_OPTIONS, CampaignConfig
from experiments.campaign.runner import campaign_stages, fit_stage, hour_budgets, hours_stage, sessions_stage, split_sets
from experiments.campaign.sessions import twin_sessions
from experiments.executor import LocalExecutor
from experiments.monitor import DEFAULT_DIR, THRESHOLDS_FILE, save_thresholds
from experiments.records import BUDGET_FIELD_ORDER, budget_to_json
from experiments.stages import progress_bar
from twin.params import DEFAULT_PARAMS_PATH, TwinParams
from twin.timebase import DECIMATION, WINDOW_FRAMES, decisions_per_hour, window_seconds

#: The shipped window detectors, in the order they are trained, and the full-rate ones beside them.
SHIPPED = SHIPPED_DETECTORS
SHIPPED_FULL_RATE = FULL_RATE_DETECTORS
PROVENANCE_FILE = "provenance.json"
#: Clean hours per split above the bare MIN_EXPECTED_EXCEEDANCES / budget: windows at a segment's
#: start or across its end are not scored, so a split holds a little less than its hours.
HOURS_MARGIN = 1.25
#: The stream the shipped detectors read (the log as written).
STREAM = "observation"


@dataclass(frozen=True)
class TrainConfig:
    """What decides the shipped detectors (all numbers in the units their names say).

    ``train_sessions`` / ``validation_sessions`` benign twin sessions of ``session_s`` s each;
    ``lstm`` the LSTM's options (detectors.lstm.LSTMConfig keywords; the campaign's by default,
    with ``lstm_max_epochs`` epochs); ``budget_per_hour`` the alarm budget the thresholds are set
    at; clean hours per split: ``HOURS_MARGIN x MIN_EXPECTED_EXCEEDANCES / budget_per_hour``
    unless ``hours_per_split`` is given; ``clean_lanes`` long sessions per split.
    """

    budget_per_hour: float = 20.0
    seed: int = 0
    train_sessions: int = 16
    validation_sessions: int = 4
    session_s: float = 10.0
    lstm_hidden: int = 64
    lstm_max_epochs: int = 60
    lstm_patience: int = 8
    lstm_max_seconds: float | None = None
    hours_per_split: float | None = None
    clean_lanes: int = 4
    clean_segment_s: float = 300.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.budget_per_hour) and self.budget_per_hour > 0):
            raise ValueError(f"budget_per_hour: expected alarms per procedure hour > 0, got {self.budget_per_hour}")
        if self.train_sessions < 1 or self.validation_sessions < 1:
            raise ValueError("train_sessions and validation_sessions: expected >= 1 each "
                             f"(got {self.train_sessions}, {self.validation_sessions})")
        if not self.session_s > 1.0:
            raise ValueError(f"session_s: expected a session longer than 1 s, got {self.session_s}")
        if self.hours_per_split is not None and not self.hours_per_split > 0:
            raise ValueError(f"hours_per_split: expected > 0 h, got {self.hours_per_split}")
        if self.hours_per_split is not None and self.budget_per_hour * self.hours_per_split < MIN_EXPECTED_EXCEEDANCES:
            raise ValueError(f"hours_per_split: {self.hours_per_split:g} h of clean decisions expect "
                             f"{self.budget_per_hour * self.hours_per_split:.3g} false alarms at {self.budget_per_hour:g}/h; "
                             f"at least {MIN_EXPECTED_EXCEEDANCES:g} are needed to measure the rate "
                             f"({MIN_EXPECTED_EXCEEDANCES / self.budget_per_hour:.3g} h or more)")
        if self.lstm_max_seconds is not None and not self.lstm_max_seconds > 0:
            raise ValueError(f"lstm_max_seconds: expected > 0 s, got {self.lstm_max_seconds}")

    @property
    def hours(self) -> float:
        """Clean procedure hours of each of the calibration and measurement splits."""
        if self.hours_per_split is not None:
            return self.hours_per_split
        return HOURS_MARGIN * MIN_EXPECTED_EXCEEDANCES / self.budget_per_hour

    def campaign(self) -> CampaignConfig:
        """The campaign configuration whose sessions, clean hours and detector options these are
        (its test split is not simulated: the detectors are tested by ``raven2-twin demo`` and
        by ``raven2-twin floors``)."""
        base = CampaignConfig.quick()
        lstm = {**LSTM_OPTIONS, "hidden": self.lstm_hidden, "max_epochs": self.lstm_max_epochs,
                "patience": self.lstm_patience, "max_seconds": self.lstm_max_seconds}
        # a segment holds whole chunks; a split shorter than a segment per lane gets one segment per lane
        lane_s = self.hours * 3600.0 / self.clean_lanes
        segment = float(min(self.clean_segment_s, max(math.ceil(lane_s), 10.0)))
        chunk = base.clean_chunk_s if segment % base.clean_chunk_s == 0 else segment  # chunks divide segments
        return dataclasses.replace(
            base, name="shipped", seed=self.seed, duration_s=self.session_s,
            train_seeds=tuple(range(1000, 1000 + self.train_sessions)),
            validation_seeds=tuple(range(2000, 2000 + self.validation_sessions)),
            test_seeds=(3000,),
            detectors=SHIPPED, streams=(STREAM,),
            detector_options={**base.detector_options, "lstm": lstm},
            budgets_per_hour=(self.budget_per_hour,),
            calibration_hours=self.hours, measurement_hours=self.hours,
            clean_lanes=self.clean_lanes, clean_segment_s=segment, clean_chunk_s=chunk)


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def git_commit(root: Path | None = None) -> dict[str, Any]:
    """The checkout's commit and whether tracked files differ from it (None when not a git checkout)."""
    root = root or Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "tracked_changes": None}
    return {"commit": head.stdout.strip(), "tracked_changes": bool(dirty.stdout.strip())}



def train_detectors(out: str | Path = DEFAULT_DIR, cfg: TrainConfig | None = None, params: TwinParams | None = None,
                    params_path: str | Path | None = None, command: str = "", threads: int | None = None,
                    progress: bool = False, work: str | Path | None = None,
                    log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Train the shipped detectors into ``out`` (module docstring); returns the provenance written.

    ``params`` default the shipped calibration (``params_path`` names the file it came from, for
    its hash); ``work`` the stage store's folder (the campaign's stages: ``sessions-<key>``,
    ``hours-<key>`` with the clean hours' window files, ``eval-<key>/models``; a rerun with the same
    configuration, parameters and code resumes from it; default: a temporary one, removed after);
    ``command`` the command line recorded as ``trained_by``.
    """
    say = log or (lambda _m: None)
    t_all = time.perf_counter()
    git = git_commit()  # the code as it is when training starts
    cfg = cfg or TrainConfig()
    if params is None:
        params = TwinParams.default()
        params_path = DEFAULT_PARAMS_PATH if DEFAULT_PARAMS_PATH.exists() else None
    camp = cfg.campaign()
    rate = params.log_rate_hz
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    wall: dict[str, float] = {}

    with tempfile.TemporaryDirectory(prefix="raven2-train-") as tmp:
        # the campaign's stages (experiments.campaign.runner), in a store under ``work`` (resumable) or a temporary one
        st = campaign_stages(camp, Path(work) if work is not None else Path(tmp), [], params)

        # 1. sessions
        t0 = time.perf_counter()
        specs = [s for s in twin_sessions(camp) if s.split in ("train", "validation")]
        sessions, _ = sessions_stage(st, camp, specs, params, LocalExecutor(1), threads, progress=progress, say=say,
                                     desc="train: sessions")
        train, val = (split_sets(sessions, split, STREAM) for split in ("train", "validation"))
        if train is None or val is None:
            raise ValueError("train-detectors: the train and validation splits need a session each")
        wall["sessions_s"] = time.perf_counter() - t0

        # 2. fit
        t0 = time.perf_counter()
        fit_on = concat([train.clean, train.injected])
        val_w = concat([val.clean, val.injected])
        fitted = {}
        fit_s = {}
        bar = progress_bar(progress, len(SHIPPED), "train: fit", "detector")
        for name in SHIPPED:
            bar.set_postfix_str(name)
            say(f"fitting {name}")
            t1 = time.perf_counter()
            fitted[name], _ = fit_stage(camp, st, STREAM, name, fit_on, val_w, progress=progress)
            fit_s[name] = time.perf_counter() - t1
            bar.update(1)
        bar.close()
        for name in SHIPPED_FULL_RATE:  # the jerk statistics from the real run, the row law from control_law
            t1 = time.perf_counter()
            fitted[name] = detector_spec(name).fit_rows(None, rate, fitted.get("control_law"))
            fit_s[name] = time.perf_counter() - t1
        wall["fit_s"] = time.perf_counter() - t0

        # 3. clean hours and thresholds
        t0 = time.perf_counter()
        manifest, _ = hours_stage(st, camp, params, threads, progress=progress, say=say, desc="train: clean hours")
        if manifest is None:
            raise ValueError("train-detectors: no clean hours to set the thresholds on")
        lanes = manifest.lanes
        wall["clean_hours_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        budgets = {name: hour_budgets(st, manifest, STREAM, det, (cfg.budget_per_hour,), rate)[0]
                   for name, det in fitted.items()}
    wall["thresholds_s"] = time.perf_counter() - t0
    bad = {n: b.reason for n, b in budgets.items() if b.threshold is None or not b.estimable}  # both splits: >= 10
    if bad:
        raise ValueError(f"alarm budget {cfg.budget_per_hour:g}/h: " + "; ".join(f"{n}: {r}" for n, r in bad.items()))

    # 4. files
    files = {}
    for name, det in fitted.items():
        path = out / f"{name}{detector_spec(name).suffix}"
        det.save(path)
        files[path.name] = name
    trained_by = command or "raven2-twin train-detectors"
    save_thresholds(out, {f: (name, float(budgets[name].threshold)) for f, name in files.items()}, trained_by)
    wall["total_s"] = time.perf_counter() - t_all
    prov = {
        "format": 1,
        "command": trained_by,
        "git": git,
        "twin_params": {"file": None if params_path is None else Path(params_path).name,
                        "sha256": None if params_path is None else sha256_file(params_path),
                        "params_json_sha256": hashlib.sha256(params.to_json().encode()).hexdigest()},
        "load_note": "sessions and clean hours cycle the loads and generators below",
        "config": dataclasses.asdict(cfg),
        "campaign_config": camp.to_dict(),
        "seeds": {"seed": cfg.seed, "train_sessions": list(camp.train_seeds),
                  "validation_sessions": list(camp.validation_seeds),
                  "clean_hour_lanes": {split: [ln.seed for ln in lanes if ln.split == split]
                                       for split in ("calibration", "measurement")}},
        "sessions": {split: [s.name for s, _ in sessions if s.split == split] for split in ("train", "validation")},
        "windows": {"train_clean": len(train.clean), "train_injected": len(train.injected),
                    "validation_clean": len(val.clean), "validation_injected": len(val.injected)},
        "time_base": {"row_rate_hz": rate, "decimation_rows_per_frame": DECIMATION, "window_frames": WINDOW_FRAMES,
                      "window_s": window_seconds(rate), "decisions_per_hour": decisions_per_hour(rate),
                      "decisions": "non-overlapping windows, as experiments.monitor scores a log"},
        "clean_hours": {"hours": manifest.hours, "decisions": manifest.decisions,
                        "expected_exceedances_needed": MIN_EXPECTED_EXCEEDANCES},
        "thresholds": {name: _budget_json(b) for name, b in budgets.items()},
        "detectors": {f: {"type": name, "bytes": (out / f).stat().st_size, "sha256": sha256_file(out / f),
                          "fit_s": fit_s[name], **_fit_info(fitted[name])} for f, name in files.items()},
        "wall_s": wall,
        "threads": threads,
    }
    from experiments.jsonio import write_json

    write_json(out / PROVENANCE_FILE, prov, indent=1)
    return prov


def _budget_json(b: AlarmBudget) -> dict[str, Any]:
    """provenance.json's shape of an alarm budget: its fields' order (records.BUDGET_FIELD_ORDER, as the
    sequential reports write it; the campaign's is BUDGET_KEYS': the committed files keep each) and two notes."""
    d = budget_to_json(b, BUDGET_FIELD_ORDER)
    d["threshold_set_on"] = "calibration clean hours (the calibration lanes: seeds.clean_hour_lanes.calibration)"
    d["rate_measured_on"] = "measurement clean hours (other lanes, other seeds: seeds.clean_hour_lanes.measurement)"
    return d


def _fit_info(det: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k in ("epochs_", "best_epoch_", "stopped_", "lead_", "n_train_"):
        v = getattr(det, k, None)
        if v is not None:
            out[k.rstrip("_")] = v if isinstance(v, str) else np.asarray(v).tolist()
    return out


def read_provenance(folder: str | Path) -> dict[str, Any]:
    """The ``provenance.json`` of a detector folder ({} when there is none)."""
    path = Path(folder) / PROVENANCE_FILE
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e})") from None


__all__ = ["SHIPPED", "THRESHOLDS_FILE", "TrainConfig", "git_commit", "read_provenance", "sha256_file", "train_detectors"]
