"""The twin's raw physics rate, measured: ``raven2-twin bench`` reports it, and the campaign,
sequential, realcheck and plant-fit runs keep it in their timings (so each run's times can be read
against the machine). In twin/: it measures the model alone, and every layer may import it."""

from __future__ import annotations

import time

import numpy as np


def mj_step_rate(load: str = "500g", seconds: float = 20.0) -> float:
    """Raw single-thread ``mj_step`` rate of the model (steps/s), stepped in C by rollout."""
    import mujoco
    from mujoco import rollout

    from twin.model import Twin

    twin = Twin(load)
    twin.set_pose()
    state0 = twin.get_state()[None]
    nstep = int(seconds / twin.model.opt.timestep)
    control = np.zeros((1, nstep, twin.model.nu))
    data = [mujoco.MjData(twin.model)]
    rollout.rollout(twin.model, data, state0, control[:, :1000])  # warm-up
    t = time.perf_counter()
    rollout.rollout(twin.model, data, state0, control)
    return nstep / (time.perf_counter() - t)
