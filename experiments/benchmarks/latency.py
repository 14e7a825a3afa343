"""Inference latency of the fast path's network (detectors.lstm.TwoHeadLSTM): one window, one thread.

The paper measures the forward pass on the robot's control host (no GPU, one thread, batch 1).
``lstm_latency`` times plain eager PyTorch and faster variants of the same network in one run,
interleaving the calls (each round times every variant once, in a rotating order) so that
background load falls on all of them alike:

- ``eager``: ``net(x)`` under ``torch.no_grad()`` (the baseline);
- ``torchscript``: ``torch.jit.trace`` then ``torch.jit.freeze``, under ``torch.inference_mode()``;
- ``numpy_fused``: a hand-fused NumPy LSTM (float32): each layer's input projection for all 30
  frames in one matrix product, then per frame one (hidden x 4 hidden) product and one ``tanh``
  over all four gates (the sigmoid gates use sigmoid(z) = (1 + tanh(z / 2)) / 2 with the 1/2
  folded into their weights).

Every variant's outputs (logit and displacement) are checked against eager's on the timed
inputs (``np.allclose``, atol 1e-5); a variant that disagrees is reported but not ranked.
"""

from __future__ import annotations

import os
import platform
import time
import warnings
from collections.abc import Callable

import numpy as np
import torch

from detectors.lstm import TwoHeadLSTM
from detectors.windows import N_CHANNELS, WINDOW
from twin.timebase import MS_PER_S

#: Tolerance of the agreement check against eager PyTorch.
ATOL = 1e-5


class NumpyLSTM:
    """A NumPy forward pass of a TwoHeadLSTM (batch 1): ``(30, channels) -> (logit, displacement)``."""

    def __init__(self, net: TwoHeadLSTM) -> None:
        lstm = net.lstm
        h = lstm.hidden_size
        # torch gate order i, f, g, o -> i, f, o, g so the three sigmoid gates are contiguous
        order = np.r_[0:h, h : 2 * h, 3 * h : 4 * h, 2 * h : 3 * h]
        scale = np.r_[np.full(3 * h, 0.5), np.ones(h)].astype(np.float32)
        self.hidden = h
        self.layers = []
        for k in range(lstm.num_layers):
            w_ih = getattr(lstm, f"weight_ih_l{k}").detach().numpy()[order] * scale[:, None]
            w_hh = getattr(lstm, f"weight_hh_l{k}").detach().numpy()[order] * scale[:, None]
            b = (getattr(lstm, f"bias_ih_l{k}") + getattr(lstm, f"bias_hh_l{k}")).detach().numpy()[order] * scale
            self.layers.append((np.ascontiguousarray(w_ih.T, np.float32), np.ascontiguousarray(w_hh.T, np.float32),
                                b.astype(np.float32)))
        self.w_cls = net.classify.weight.detach().numpy()[0].astype(np.float32)
        self.b_cls = float(net.classify.bias.detach().numpy()[0])
        self.w_reg = np.ascontiguousarray(net.regress.weight.detach().numpy().T, np.float32)
        self.b_reg = net.regress.bias.detach().numpy().astype(np.float32)

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        h3 = 3 * self.hidden
        seq = np.asarray(x, np.float32)
        h = np.zeros(self.hidden, np.float32)
        last = len(self.layers) - 1
        for k, (w_ih, w_hh, b) in enumerate(self.layers):
            gates_in = seq @ w_ih + b
            h = np.zeros(self.hidden, np.float32)
            c = np.zeros(self.hidden, np.float32)
            out = np.empty((len(seq), self.hidden), np.float32) if k < last else None
            for t in range(len(seq)):
                z = np.tanh(gates_in[t] + h @ w_hh)
                s = 0.5 * z[:h3] + 0.5
                c = s[self.hidden : 2 * self.hidden] * c + s[: self.hidden] * z[h3:]
                h = s[2 * self.hidden : h3] * np.tanh(c)
                if out is not None:
                    out[t] = h
            if out is not None:
                seq = out
        return float(h @ self.w_cls + self.b_cls), h @ self.w_reg + self.b_reg


def _percentiles(times_s: list[float]) -> dict[str, float]:
    ms = np.asarray(times_s) * MS_PER_S
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()), "min_ms": float(ms.min())}


def lstm_latency(n_calls: int = 2000, warmup: int = 200, hidden: int = 64, layers: int = 2, seed: int = 0,
                 net: TwoHeadLSTM | None = None) -> dict:
    """Single-thread batch-1 forward-pass latency (ms, p50/p99) of eager PyTorch and the variants.

    ``net``: a trained network (e.g. ``LSTMDetector.net_``); default a freshly initialised one of
    ``hidden`` units and ``layers`` layers (latency does not depend on the weights). Returns the
    figures per variant, each variant's speed-up over eager (p50 and p99 ratios), whether its
    outputs match eager's (allclose, atol 1e-5) and the fastest matching variant.
    """
    if n_calls < 1 or warmup < 0:
        raise ValueError(f"lstm_latency: need n_calls >= 1 and warmup >= 0, got {n_calls}, {warmup}")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(seed)
        net = (net if net is not None else TwoHeadLSTM(N_CHANNELS, hidden, layers)).eval()
        rng = np.random.default_rng(seed)
        inputs = [rng.standard_normal((1, WINDOW, N_CHANNELS)).astype(np.float32) for _ in range(8)]
        tensors = [torch.from_numpy(x) for x in inputs]

        def eager(i: int) -> tuple[float, np.ndarray]:
            with torch.no_grad():
                logit, disp = net(tensors[i])
            return float(logit[0]), disp[0].numpy()

        with torch.no_grad(), warnings.catch_warnings():
            # TorchScript is deprecated in favour of torch.compile/export, and the trace fixes the
            # (1, 30, channels) shape: both expected for a batch-1 monitor.
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            scripted = torch.jit.freeze(torch.jit.trace(net, tensors[0]).eval())

        def torchscript(i: int) -> tuple[float, np.ndarray]:
            with torch.inference_mode():
                logit, disp = scripted(tensors[i])
            return float(logit[0]), disp[0].numpy()

        fused = NumpyLSTM(net)

        def numpy_fused(i: int) -> tuple[float, np.ndarray]:
            return fused(inputs[i][0])

        variants: dict[str, Callable[[int], tuple[float, np.ndarray]]] = {
            "eager": eager, "torchscript": torchscript, "numpy_fused": numpy_fused,
        }
        names = list(variants)
        agree: dict[str, float] = dict.fromkeys(names, 0.0)
        for i in range(len(inputs)):
            ref_logit, ref_disp = eager(i)
            for name in names:
                logit, disp = variants[name](i)
                diff = max(abs(logit - ref_logit), float(np.max(np.abs(disp - ref_disp))))
                agree[name] = max(agree[name], diff)
        times: dict[str, list[float]] = {name: [] for name in names}
        clock = time.perf_counter
        for k in range(warmup + n_calls):
            i = k % len(inputs)
            rot = k % len(names)
            for name in names[rot:] + names[:rot]:
                fn = variants[name]
                t = clock()
                fn(i)
                dt = clock() - t
                if k >= warmup:
                    times[name].append(dt)
        stats = {name: _percentiles(times[name]) for name in names}
        base = stats["eager"]
        out_variants = {}
        for name in names[1:]:
            s = stats[name]
            out_variants[name] = {
                **s,
                "speedup_p50": base["p50_ms"] / s["p50_ms"],
                "speedup_p99": base["p99_ms"] / s["p99_ms"],
                "max_abs_diff": agree[name],
                "allclose": bool(agree[name] <= ATOL),
            }
        matching = [n for n in out_variants if out_variants[n]["allclose"]]
        fastest = min(matching, key=lambda n: out_variants[n]["p50_ms"]) if matching else None
        return {
            "eager": base,
            "variants": out_variants,
            "fastest": fastest,
            "ratio_eager_over_fastest_p50": None if fastest is None else out_variants[fastest]["speedup_p50"],
            "n_calls": n_calls,
            "warmup": warmup,
            "hidden": net.lstm.hidden_size,
            "layers": net.lstm.num_layers,
            "batch": 1,
            "window": [WINDOW, N_CHANNELS],
            "threads": 1,
            "atol": ATOL,
            "torch": torch.__version__,
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                       f"python {platform.python_version()}",
        }
    finally:
        torch.set_num_threads(before)
