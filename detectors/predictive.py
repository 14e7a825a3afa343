"""The predictive detector: the LSTM regression head's forecast of the next 20 frames against the realised motion.

The paper's fast path has a regression head (detectors.lstm.TwoHeadLSTM) that forecasts the tip
displacement over the ``HORIZON`` = 20 frames after its input; the paper proposed, and never
evaluated, its forecast error as a detection statistic. Here the same network (two LSTM layers,
the regression head; the classification head is not trained and not used) is trained on CLEAN
windows only, regression loss only, and then frozen: it forecasts from the first
``PREFIX`` = WINDOW - HORIZON = 10 frames of a window (the paper's 19 channels, normalised with
clean training statistics) the displacement of the tip over the window's remaining 20 frames,
from frame 9 to frame 29. The realised displacement is FK of the window's own reported joints at
frame 29 minus at frame 9 (m; twin.kinematics.tip_position of the x position channels, so on the
command stream it is the commanded motion). The score is the Euclidean distance between forecast
and realised displacement, in mm.

Why inside the window, and not the window's ``target`` (the 20 frames after it): a window is a
self-contained decision (detectors.windows), the clean hours store no frames beyond a window and
the campaign's injected pieces end at the window's last row (``target`` is NaN there), so the
future beyond a window is not part of a decision. The campaign's injection onsets lie in the
window's middle third (frames 10..20), after the prefix: the forecast is made from clean frames and
the attack shows in the realised motion (a C step on the reported joint; an A or B pushing the arm
off the motion the prefix predicts). Why its own network rather than the campaign's fitted LSTM
frozen: that network's regression head forecasts beyond a full 30-frame window, and the campaign
fits each registered detector from its training windows alone.

Training: Adam, MSE on normalised targets, deterministic for a given seed and thread count;
given validation windows (their clean ones are used), early stopping on the validation loss with
``patience`` and ``min_delta`` as in detectors.lstm, keeping the best network.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Self

import numpy as np
import torch
from torch import nn

from detectors.lstm import EarlyStopping, TorchNetDetector, TwoHeadLSTM, _Threads
from detectors.windows import HORIZON, N_CHANNELS, WINDOW, Normalizer, WindowSet, reported_joints
from twin.kinematics import MM_PER_M, tip_position

#: Frames the forecast is made from: the window's first third, before any campaign onset.
PREFIX = WINDOW - HORIZON


@dataclass(frozen=True)
class PredictiveConfig:
    """Network size and training budget (as detectors.lstm.LSTMConfig; regression only)."""

    hidden: int = 64
    layers: int = 2
    learning_rate: float = 1e-3
    batch_size: int = 64
    max_epochs: int = 60
    max_seconds: float | None = None
    patience: int = 8
    min_delta: float = 1e-3
    seed: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        if min(self.hidden, self.layers, self.batch_size, self.max_epochs, self.threads, self.patience) < 1:
            raise ValueError("PredictiveConfig: hidden, layers, batch_size, max_epochs, threads and patience must be >= 1")
        if not self.learning_rate > 0 or not self.min_delta >= 0:
            raise ValueError(f"PredictiveConfig: need learning_rate > 0 and min_delta >= 0, got {self.learning_rate}, "
                             f"{self.min_delta}")
        if self.max_seconds is not None and not self.max_seconds > 0:
            raise ValueError(f"PredictiveConfig.max_seconds must be > 0 or None, got {self.max_seconds}")


def _finite(windows: WindowSet) -> None:
    if len(windows) and not np.isfinite(windows.x).all():
        bad = int(np.argmax(~np.isfinite(windows.x).all(axis=(1, 2))))
        raise ValueError(f"predictive: window {bad} (session {windows.session[bad]!r}) has non-finite channels in x")


def realised_displacement(windows: WindowSet) -> np.ndarray:
    """Tip displacement (n, 3), m, from frame PREFIX - 1 to the window's last frame: FK of the window's reported joints."""
    q = reported_joints(windows.x)
    return tip_position(q[:, WINDOW - 1]) - tip_position(q[:, PREFIX - 1])


class Predictive(TorchNetDetector):
    """Forecast error of a clean-trained, frozen LSTM regression head (mm).

    Fitted: ``x_norm_``, ``target_norm_`` (Normalizer of the clean inputs and realised
    displacements), ``net_`` (TwoHeadLSTM; its regression head), ``loss_history_``,
    ``val_history_`` (mean normalised MSE per epoch), ``best_epoch_``, ``stopped_``, ``epochs_``,
    ``train_seconds_``, ``n_train_``.
    """

    config_type = PredictiveConfig
    #: Called with (epochs done, max_epochs) after every training epoch (progress bars); not saved.
    epoch_callback: Callable[[int, int], None] | None = None

    def _net(self) -> TwoHeadLSTM:
        return TwoHeadLSTM(N_CHANNELS, self.config.hidden, self.config.layers)

    def _inputs(self, windows: WindowSet) -> torch.Tensor:
        return torch.as_tensor(self.x_norm_.apply(windows.x[:, :PREFIX]), dtype=torch.float32)

    def _targets(self, windows: WindowSet) -> torch.Tensor:
        return torch.as_tensor(self.target_norm_.apply(realised_displacement(windows)), dtype=torch.float32)

    def fit(self, train: WindowSet, validation: WindowSet | None = None) -> Self:
        """Train the regression head on the clean training windows (early stopping on the clean
        ``validation`` windows when given) and freeze it."""
        clean = train.take(train.label == 0)
        if len(clean) < 2:
            raise ValueError(f"Predictive.fit: need at least 2 clean training windows, got {len(clean)}")
        _finite(clean)
        cfg = self.config
        self.x_norm_ = Normalizer.fit(clean.x[:, :PREFIX])
        self.target_norm_ = Normalizer.fit(realised_displacement(clean))
        val = None if validation is None else validation.take(validation.label == 0)
        with _Threads(cfg.threads):
            torch.manual_seed(cfg.seed)
            net = self._net()
            opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate)
            x, y = self._inputs(clean), self._targets(clean)
            vx, vy = (self._inputs(val), self._targets(val)) if val is not None and len(val) else (None, None)
            gen = torch.Generator().manual_seed(cfg.seed)
            history: list[float] = []
            val_history: list[float] = []
            stop, stopped = EarlyStopping(cfg.patience, cfg.min_delta), "max_epochs"
            start = time.perf_counter()
            for _ in range(cfg.max_epochs):
                net.train()
                order = torch.randperm(len(x), generator=gen)
                total = 0.0
                for lo in range(0, len(order), cfg.batch_size):
                    i = order[lo : lo + cfg.batch_size]
                    loss = nn.functional.mse_loss(net(x[i])[1], y[i])
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    total += float(loss.detach()) * len(i)
                history.append(total / len(x))
                if self.epoch_callback is not None:
                    self.epoch_callback(len(history), cfg.max_epochs)
                if vx is not None:
                    net.eval()
                    with torch.no_grad():
                        v = float(nn.functional.mse_loss(net(vx)[1], vy))
                    val_history.append(v)
                    if stop.update(v, net, len(history)):
                        stopped = "early stopping"
                        break
                if cfg.max_seconds is not None and time.perf_counter() - start > cfg.max_seconds:
                    stopped = "max_seconds"
                    break
            self.best_epoch_ = stop.restore(net, len(history))
            self.train_seconds_ = time.perf_counter() - start
        self.net_ = net.eval()
        self.loss_history_, self.val_history_ = history, val_history
        self.stopped_, self.epochs_, self.n_train_ = stopped, len(history), len(clean)
        self.fitted_ = True
        return self

    def forecast(self, windows: WindowSet) -> np.ndarray:
        """The frozen regression head's forecast (n, 3), m: tip displacement from frame PREFIX - 1 to frame 29."""
        self._check_fitted()
        _finite(windows)
        if len(windows) == 0:
            return np.zeros((0, 3))
        x = self._inputs(windows)
        out = []
        with _Threads(self.config.threads), torch.no_grad():
            for lo in range(0, len(x), 4096):
                out.append(self.net_(x[lo : lo + 4096])[1].numpy())
        return self.target_norm_.invert(np.concatenate(out).astype(float))

    def residual(self, windows: WindowSet) -> np.ndarray:
        """Forecast minus realised displacement (n, 3), m."""
        return self.forecast(windows) - realised_displacement(windows)

    def score(self, windows: WindowSet) -> np.ndarray:
        """|forecast - realised| per window, mm."""
        return np.linalg.norm(self.residual(windows), axis=1) * MM_PER_M

    def _state(self) -> dict[str, Any]:
        return self._net_state()

    def _restore(self, state: dict[str, Any]) -> None:
        self._restore_net(state)
