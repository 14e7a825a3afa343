"""The fast path: a two-layer LSTM over one 30 x 19 window with two heads (the paper's detector).

The final hidden state of the top layer feeds a classification head (one logit: injected or
not) and a regression head (three numbers: the tip displacement over the next 20 frames, m,
as WindowSet.target). The regression loss is computed on clean windows only, so the encoder
learns undisturbed motion, and weighs more than the classification loss. Inputs and
regression targets are normalised with statistics of the clean training windows, frozen and
saved with the model. Training runs on the CPU within a budget (epochs, windows, seconds),
Adam without weight decay, and is deterministic for a given seed and thread count. Given
validation windows (other sessions), training stops early: after each epoch the weighted loss
on the validation windows is recorded, and when it has not improved by more than ``min_delta``
(relative) for ``patience`` epochs training stops; the network of the lowest validation loss is kept (the
curves are kept with the model: ``loss_history_``, ``val_history_``, ``val_cls_history_``,
``best_epoch_``).
"""

from __future__ import annotations

import copy
import math
import time
from abc import abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np
import torch
from torch import nn

from detectors.base import Detector
from detectors.windows import N_CHANNELS, Normalizer, WindowSet
from twin.atomic import atomic_path

SCORE_OUTPUTS = ("logit", "probability")
#: Validation curves early stopping can watch: the classification head's loss, or the weighted sum.
STOP_ON = ("classification", "loss")


@dataclass(frozen=True)
class LSTMConfig:
    """Configuration of the network and its training budget.

    ``score_output`` ``logit`` (default: same ranking as the probability, without saturating
    to ties at 1.0) or ``probability`` (sigmoid of the logit). ``max_windows`` caps the training
    windows (a seeded random subset); ``max_seconds`` stops training after that wall time.
    ``patience`` epochs without a validation-loss improvement of more than ``min_delta``
    (relative) stop training when validation windows are given, on the classification loss
    (``stop_on`` ``classification``: the detector's own task) or the weighted loss (``loss``); ``balance`` weighs the
    classification loss so both labels count equally (a training set with few injected windows
    otherwise pulls every logit toward clean).
    """

    hidden: int = 64
    layers: int = 2
    reg_weight: float = 2.0
    cls_weight: float = 1.0
    learning_rate: float = 1e-3
    batch_size: int = 64
    max_epochs: int = 20
    max_windows: int | None = None
    max_seconds: float | None = None
    seed: int = 0
    threads: int = 1
    score_output: str = "logit"
    patience: int = 10
    min_delta: float = 1e-3
    balance: bool = False
    stop_on: str = "classification"

    def __post_init__(self) -> None:
        if self.hidden < 1 or self.layers < 1 or self.batch_size < 1 or self.max_epochs < 1 or self.threads < 1:
            raise ValueError("LSTMConfig: hidden, layers, batch_size, max_epochs and threads must be >= 1")
        if not (self.cls_weight >= 0 and self.reg_weight > self.cls_weight):
            raise ValueError(
                f"LSTMConfig: the regression weight must exceed the classification weight (>= 0), "
                f"got reg {self.reg_weight}, cls {self.cls_weight}"
            )
        if self.learning_rate <= 0:
            raise ValueError(f"LSTMConfig.learning_rate must be > 0, got {self.learning_rate}")
        if self.max_windows is not None and self.max_windows < 2:
            raise ValueError(f"LSTMConfig.max_windows must be >= 2 or None, got {self.max_windows}")
        if self.max_seconds is not None and self.max_seconds <= 0:
            raise ValueError(f"LSTMConfig.max_seconds must be > 0 or None, got {self.max_seconds}")
        if self.patience < 1 or not self.min_delta >= 0:
            raise ValueError(f"LSTMConfig: need patience >= 1 and min_delta >= 0, got {self.patience}, {self.min_delta}")
        if self.stop_on not in STOP_ON:
            raise ValueError(f"LSTMConfig.stop_on {self.stop_on!r}: expected one of {STOP_ON}")
        if self.score_output not in SCORE_OUTPUTS:
            raise ValueError(f"LSTMConfig.score_output {self.score_output!r}: expected one of {SCORE_OUTPUTS}")


class TwoHeadLSTM(nn.Module):
    """LSTM encoder (batch, 30, channels) -> final hidden state -> (logit (batch,), displacement (batch, 3))."""

    def __init__(self, n_in: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.lstm = nn.LSTM(n_in, hidden, num_layers=layers, batch_first=True)
        self.classify = nn.Linear(hidden, 1)
        self.regress = nn.Linear(hidden, 3)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _, (h, _) = self.lstm(x)
        z = h[-1]
        return self.classify(z).squeeze(-1), self.regress(z)


@dataclass(frozen=True)
class _Batch:
    x: torch.Tensor
    label: torch.Tensor
    target: torch.Tensor
    reg_mask: torch.Tensor

    def take(self, i: torch.Tensor) -> _Batch:
        return _Batch(self.x[i], self.label[i], self.target[i], self.reg_mask[i])


class _Threads:
    """Run with torch's intra-op thread count set, restoring it afterwards."""

    def __init__(self, n: int) -> None:
        self.n, self.before = n, torch.get_num_threads()

    def __enter__(self) -> None:
        torch.set_num_threads(self.n)

    def __exit__(self, *exc: object) -> None:
        torch.set_num_threads(self.before)


class EarlyStopping:
    """Early stopping on a validation loss, as both torch detectors train: keep the network of
    the lowest loss; stop once ``patience`` epochs pass without a real improvement (a loss below
    the last reference by ``min_delta`` of it)."""

    def __init__(self, patience: int, min_delta: float) -> None:
        self.patience, self.min_delta = patience, min_delta
        self.best, self.best_state, self.best_epoch = math.inf, None, 0
        self.ref, self.ref_epoch = math.inf, 0

    def update(self, loss: float, net: nn.Module, epoch: int) -> bool:
        """Record epoch ``epoch``'s (1-based) validation ``loss``; True when training should stop."""
        if loss < self.best:  # keep the network of the lowest validation loss
            self.best, self.best_state, self.best_epoch = loss, copy.deepcopy(net.state_dict()), epoch
        if loss < self.ref - self.min_delta * abs(self.ref if math.isfinite(self.ref) else 0.0):
            self.ref, self.ref_epoch = loss, epoch  # a real improvement resets the patience
            return False
        return epoch - self.ref_epoch >= self.patience

    def restore(self, net: nn.Module, epochs: int) -> int:
        """Load the kept network into ``net``; returns the 1-based epoch it came from (``epochs``,
        the last, when no validation loss was recorded)."""
        if self.best_state is None:
            return epochs
        net.load_state_dict(self.best_state)
        return self.best_epoch


class TorchNetDetector(Detector):
    """A detector whose fitted state is a torch network with frozen input and target
    normalisers and its training record: the one home of saving and restoring that state
    (``_net_state`` / ``_restore_net``), written with torch.save atomically. Subclasses set
    ``_net()`` and add their own fields to ``_state`` / ``_restore``."""

    @abstractmethod
    def _net(self) -> nn.Module:
        """A fresh, untrained network of this configuration."""

    def _net_state(self) -> dict[str, Any]:
        return {
            "state_dict": self.net_.state_dict(),
            "x_norm": self.x_norm_.to_dict(),
            "target_norm": self.target_norm_.to_dict(),
            "loss_history": list(self.loss_history_),
            "val_history": list(self.val_history_),
            "best_epoch": int(self.best_epoch_),
            "stopped": self.stopped_,
            "train_seconds": self.train_seconds_,
            "n_train": self.n_train_,
        }

    def _restore_net(self, state: dict[str, Any]) -> None:
        net = self._net()
        net.load_state_dict(state["state_dict"])
        self.net_ = net.eval()
        self.x_norm_ = Normalizer.from_dict(state["x_norm"])
        self.target_norm_ = Normalizer.from_dict(state["target_norm"])
        self.loss_history_ = list(state["loss_history"])
        self.val_history_ = list(state["val_history"])
        self.best_epoch_ = int(state["best_epoch"])
        self.stopped_ = str(state["stopped"])
        self.epochs_ = len(self.loss_history_)
        self.train_seconds_ = float(state["train_seconds"])
        self.n_train_ = int(state["n_train"])

    @staticmethod
    def _write(path: Path, doc: dict[str, Any]) -> None:
        """torch.save to a temporary file beside ``path``, then an atomic replace."""
        with atomic_path(path) as tmp:
            torch.save(doc, tmp)

    @staticmethod
    def _read(path: Path) -> dict[str, Any]:
        return torch.load(path, map_location="cpu", weights_only=True)


class LSTMDetector(TorchNetDetector):
    """The two-head LSTM fast path.

    Fitted: ``x_norm_`` and ``target_norm_`` (Normalizer), ``net_`` (TwoHeadLSTM),
    ``loss_history_`` (mean weighted training loss per epoch), ``val_history_`` and
    ``val_cls_history_`` (validation weighted and classification loss per epoch; empty without
    validation), ``best_epoch_`` (1-based epoch whose network is kept),
    ``stopped_`` (why training ended: ``early stopping``, ``max_epochs``, ``max_seconds``),
    ``epochs_`` run, ``train_seconds_`` (wall time of the training loop, s), ``n_train_`` windows.
    """

    config_type = LSTMConfig
    #: Called with (epochs done, max_epochs) after every training epoch (progress bars); not saved.
    epoch_callback: Callable[[int, int], None] | None = None

    def _net(self) -> TwoHeadLSTM:
        return TwoHeadLSTM(N_CHANNELS, self.config.hidden, self.config.layers)

    def _subset(self, train: WindowSet) -> WindowSet:
        cap = self.config.max_windows
        if cap is None or len(train) <= cap:
            return train
        idx = np.sort(np.random.default_rng(self.config.seed).choice(len(train), cap, replace=False))
        return train.take(idx)

    def _tensors(self, w: WindowSet) -> _Batch:
        clean = (w.label == 0) & np.isfinite(w.target).all(axis=1)
        target = np.where(clean[:, None], self.target_norm_.apply(np.nan_to_num(w.target)), 0.0)
        return _Batch(
            torch.as_tensor(self.x_norm_.apply(w.x), dtype=torch.float32),
            torch.as_tensor(w.label, dtype=torch.float32),
            torch.as_tensor(target, dtype=torch.float32),
            torch.as_tensor(clean),
        )

    def _loss_parts(self, net: TwoHeadLSTM, b: _Batch) -> tuple[torch.Tensor, torch.Tensor]:
        logit, disp = net(b.x)
        cls = nn.functional.binary_cross_entropy_with_logits(logit, b.label, pos_weight=self.pos_weight_)
        reg = ((disp - b.target) ** 2).mean(dim=1)[b.reg_mask].mean() if b.reg_mask.any() else logit.new_zeros(())
        return cls, reg

    def _loss(self, net: TwoHeadLSTM, b: _Batch) -> torch.Tensor:
        cls, reg = self._loss_parts(net, b)
        return self.config.cls_weight * cls + self.config.reg_weight * reg

    def fit(self, train: WindowSet, validation: WindowSet | None = None) -> Self:
        """Train on labelled training windows (both labels needed) within the configured budget,
        stopping early on ``validation`` (windows of other sessions) when given."""
        train = self._subset(train)
        if not (train.label == 0).any() or not (train.label == 1).any():
            raise ValueError("LSTMDetector.fit: training windows need both clean (0) and injected (1) labels")
        clean = train.take(train.label == 0)
        self.x_norm_ = Normalizer.fit(clean.x)
        self.target_norm_ = Normalizer.fit(clean.target)
        cfg = self.config
        n_pos = float((train.label == 1).sum())
        self.pos_weight_ = torch.tensor((len(train) - n_pos) / n_pos if cfg.balance else 1.0)
        with _Threads(cfg.threads):
            torch.manual_seed(cfg.seed)
            net = self._net()
            opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, weight_decay=0.0)
            data = self._tensors(train)
            val = self._tensors(validation) if validation is not None and len(validation) else None
            gen = torch.Generator().manual_seed(cfg.seed)
            history: list[float] = []
            val_history: list[float] = []
            val_cls: list[float] = []
            stop, stopped = EarlyStopping(cfg.patience, cfg.min_delta), "max_epochs"
            start = time.perf_counter()
            for _ in range(cfg.max_epochs):
                history.append(self._epoch(net, opt, data, gen))
                if self.epoch_callback is not None:
                    self.epoch_callback(len(history), cfg.max_epochs)
                if val is not None:
                    total, cls = self._eval_loss(net, val)
                    val_history.append(total)
                    val_cls.append(cls)
                    if stop.update(cls if cfg.stop_on == "classification" else total, net, len(history)):
                        stopped = "early stopping"
                        break
                if cfg.max_seconds is not None and time.perf_counter() - start > cfg.max_seconds:
                    stopped = "max_seconds"
                    break
            self.best_epoch_ = stop.restore(net, len(history))
            self.train_seconds_ = time.perf_counter() - start
        self.net_ = net.eval()
        self.loss_history_ = history
        self.val_history_ = val_history
        self.val_cls_history_ = val_cls
        self.stopped_ = stopped
        self.epochs_ = len(history)
        self.n_train_ = len(train)
        self.fitted_ = True
        return self

    def _eval_loss(self, net: TwoHeadLSTM, data: _Batch) -> tuple[float, float]:
        """(weighted loss, classification loss) on ``data``, means over windows."""
        net.eval()
        total = cls_total = 0.0
        with torch.no_grad():
            for lo in range(0, len(data.x), 1024):
                i = torch.arange(lo, min(lo + 1024, len(data.x)))
                cls, reg = self._loss_parts(net, data.take(i))
                total += float(self.config.cls_weight * cls + self.config.reg_weight * reg) * len(i)
                cls_total += float(cls) * len(i)
        return total / len(data.x), cls_total / len(data.x)

    def _epoch(self, net: TwoHeadLSTM, opt: torch.optim.Optimizer, data: _Batch, gen: torch.Generator) -> float:
        net.train()
        order = torch.randperm(len(data.x), generator=gen)
        total, count = 0.0, 0
        for lo in range(0, len(order), self.config.batch_size):
            i = order[lo : lo + self.config.batch_size]
            loss = self._loss(net, data.take(i))
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(i)
            count += len(i)
        return total / count

    def _forward(self, windows: WindowSet) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        x = torch.as_tensor(self.x_norm_.apply(windows.x), dtype=torch.float32)
        logits, disp = [], []
        with _Threads(self.config.threads), torch.no_grad():
            for lo in range(0, len(x), 1024):
                lg, d = self.net_(x[lo : lo + 1024])
                logits.append(lg.numpy())
                disp.append(d.numpy())
        if not logits:
            return np.zeros(0), np.zeros((0, 3))
        return np.concatenate(logits).astype(float), np.concatenate(disp).astype(float)

    def score(self, windows: WindowSet) -> np.ndarray:
        """The classification head's logit (or its sigmoid, per ``score_output``) per window."""
        logit, _ = self._forward(windows)
        return logit if self.config.score_output == "logit" else 1.0 / (1.0 + np.exp(-logit))

    def predict_displacement(self, windows: WindowSet) -> np.ndarray:
        """The regression head: predicted tip displacement over the next 20 frames (n, 3), m."""
        _, disp = self._forward(windows)
        return self.target_norm_.invert(disp)

    def _state(self) -> dict[str, Any]:
        return {**self._net_state(), "val_cls_history": list(self.val_cls_history_),
                "pos_weight": float(self.pos_weight_)}

    def _restore(self, state: dict[str, Any]) -> None:
        self._restore_net(state)
        self.val_cls_history_ = list(state["val_cls_history"])
        self.pos_weight_ = torch.tensor(float(state["pos_weight"]))
