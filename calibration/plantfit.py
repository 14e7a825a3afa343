"""Fit the twin's plant (positioning motors) to the real 1 kHz DAC-to-motion recording.

Problem: the recorded DAC counts drive the three positioning motors (``calibration.realcheck``
``DacPlant``); every ``HORIZON_S`` the twin restarts from the recorded motor state and predicts
the motor velocities up to 100 ms ahead. The residual is the velocity error over the fit part of
the recording (``FIT_FRACTION_DAC``), each motor divided by its recorded velocity SD so the three
weigh alike. Free parameters (per motor, as log scales of the model's values, so TwinParams
scales): rotor inertia, motor Coulomb friction, motor viscous damping, and optionally the DAC
gain (which gravity, a known torque, separates from inertia and friction).

Two optimisers on the same residual: ``scipy.optimize.least_squares`` (trust region reflective,
finite-difference Jacobian whose columns run as one batched ``mujoco.rollout`` call) and
``mujoco.sysid`` (MuJoCo's box-constrained Gauss-Newton over batched rollouts, see ``fit_sysid``).
Spread: a bootstrap over the 100 ms segments, refitting from the optimum (``bootstrap``).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from calibration.identify import r_squared
from calibration.realcheck import DEFAULT_RIG, FIT_FRACTION_DAC, HORIZON_S, DacPlant, skill, split_row
from twin.params import TICK, TwinParams
from twin.realdata import DacRecording
from twin.transmission import POSITIONING

_P = list(POSITIONING)
#: TwinParams fields the fit may free, each a per-motor scale of the model's value.
FIELDS = ("rotor_inertia_scale", "motor_friction_scale", "motor_viscous_scale", "dac_gain_scale", "dac_offset_nm",
          "cable_stiffness_scales")
#: Bounds of the fit's coordinates: log of each scale (0.01x to 1000x the model's value), and
#: the DAC offset in units of OFFSET_UNIT capstan Nm
LOG_BOUNDS = (np.log(1e-2), np.log(1e3))
OFFSET_UNIT = 0.01  #: Nm of capstan torque per unit of the offset coordinate
OFFSET_BOUNDS = (-50.0, 50.0)  #: +-0.5 Nm, about 1,850 DAC counts


@dataclass(frozen=True)
class FitResult:
    """A fitted plant: the parameters, the scales, cost and budget."""

    params: TwinParams
    scales: dict
    cost: float
    evaluations: int
    wall_s: float
    optimizer: str


class PlantProblem:
    """The restart-every-100-ms velocity residual on rows [first, last) of a DAC recording."""

    def __init__(self, rec: DacRecording, base: TwinParams, fields: tuple[str, ...] = FIELDS[:3],
                 rows: tuple[int, int] | None = None, segments: np.ndarray | None = None,
                 horizon_s: float = HORIZON_S, limits: dict[str, dict[int, tuple[float, float]]] | None = None,
                 rig: str = DEFAULT_RIG, tool_pd: bool = True, score_motors: tuple[int, ...] = (0, 1, 2)) -> None:
        self.rec, self.base, self.fields = rec, base, fields
        #: motors whose velocity error the residual counts (the others are still simulated and scored)
        self.score_motors = tuple(score_motors)
        #: per-motor bounds in the field's own units (scale, or Nm for the offset): field -> motor -> (lo, hi)
        self.limits = limits or {}
        #: the replay runs ``rig`` (its filter, latency, tool PD); ``base`` keeps its own rig name
        self.plant = DacPlant(base, rig=rig, tool_pd=tool_pd)
        self.rig, self.tool_pd = self.plant.rig.name, tool_pd
        h = int(round(horizon_s / TICK))
        first, last = rows if rows is not None else (0, split_row(len(rec.time), FIT_FRACTION_DAC))
        starts = np.arange(first, last - h, h)
        self.starts = starts if segments is None else starts[segments]
        self.h = h
        self.restarts = self.plant.restarts(rec, self.starts, h)
        self.state0 = self.restarts.state0
        #: the positioning DAC torque of each segment's steps, no rig (the sysid comparison's input)
        torque = self.plant.torque(rec.dac)
        self.ctrl = np.stack([torque[s : s + h] for s in self.starts])
        self.target = np.stack([rec.mvel[s + 1 : s + 1 + h] for s in self.starts])  # (nseg, h, 3)
        #: persistence: each restart's recorded velocity held over its segment
        self.held = np.repeat(rec.mvel[self.starts][:, None], h, axis=1)
        self.scale = np.std(rec.mvel[first:last], axis=0)
        m, tw = self.plant.model, self.plant.twin
        self._dof = tw.dof_rotor[_P]
        self._act = tw.act_motor[_P]
        self._base = {"rotor_inertia_scale": m.dof_armature[self._dof].copy(),
                      "motor_friction_scale": m.dof_frictionloss[self._dof].copy(),
                      "motor_viscous_scale": m.dof_damping[self._dof].copy(),
                      "dac_gain_scale": m.actuator_gear[self._act, 0].copy(),
                      "cable_stiffness_scales": m.tendon_stiffness[tw.tendon[_P]].copy()}
        self._tendon = tw.tendon[_P]
        self._start = np.concatenate([self._coord(f, np.asarray(getattr(base, f), float)) for f in fields])
        self._base["dac_offset_nm"] = np.asarray(base.dac_offset_nm, float)
        self.evaluations = 0
        self._datas = [mujoco.MjData(m) for _ in range(2)]

    @staticmethod
    def _coord(field: str, value: np.ndarray) -> np.ndarray:
        return value / OFFSET_UNIT if field == "dac_offset_nm" else np.log(value)

    @staticmethod
    def _value(field: str, coord: np.ndarray) -> np.ndarray:
        return coord * OFFSET_UNIT if field == "dac_offset_nm" else np.exp(coord)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds of the coordinates: the default range, narrowed per motor by ``limits``."""
        lo = np.concatenate([np.full(3, OFFSET_BOUNDS[0] if f == "dac_offset_nm" else LOG_BOUNDS[0]) for f in self.fields])
        hi = np.concatenate([np.full(3, OFFSET_BOUNDS[1] if f == "dac_offset_nm" else LOG_BOUNDS[1]) for f in self.fields])
        for i, f in enumerate(self.fields):
            for motor, (a, b) in self.limits.get(f, {}).items():
                lo[3 * i + motor] = max(lo[3 * i + motor], float(self._coord(f, np.asarray(a, float))))
                hi[3 * i + motor] = min(hi[3 * i + motor], float(self._coord(f, np.asarray(b, float))))
        if np.any(lo >= hi):
            raise ValueError("plant fit: a per-motor limit leaves an empty range")
        return lo, hi

    @property
    def n(self) -> int:
        """Number of free parameters."""
        return 3 * len(self.fields)

    def x0(self) -> np.ndarray:
        """Log scales of the base parameters."""
        return self._start.copy()

    def model_for(self, x: np.ndarray) -> mujoco.MjModel:
        """A copy of the model at coordinates x (scales of the MJCF values; offsets in Nm)."""
        m = copy.copy(self.plant.model)
        x = np.asarray(x)
        offset = self._base["dac_offset_nm"]
        for i, f in enumerate(self.fields):
            sl = slice(3 * i, 3 * i + 3)
            if f == "dac_offset_nm":
                offset = self._value(f, x[sl])
                continue
            # the base model already carries the base params' values: scale relative to them
            r = self._value(f, x[sl]) / self._value(f, self._start[sl])
            if f == "rotor_inertia_scale":
                m.dof_armature[self._dof] = self._base[f] * r
            elif f == "motor_friction_scale":
                m.dof_frictionloss[self._dof] = self._base[f] * r
            elif f == "motor_viscous_scale":
                m.dof_damping[self._dof] = self._base[f] * r
            elif f == "dac_gain_scale":
                m.actuator_gear[self._act, 0] = self._base[f] * r
            elif f == "cable_stiffness_scales":
                m.tendon_stiffness[self._tendon] = self._base[f] * r
        if "dac_offset_nm" in self.fields or "dac_gain_scale" in self.fields:
            # ctrl carries the base gain's torque plus the base offset (DacPlant.positioning_torque);
            # the gear scales all of it by gain_rel, so a bias makes the force gain x DAC + offset,
            # the offset not scaled by the gain (as TwinParams has it), whatever order the fields come in
            m.actuator_biastype[self._act] = mujoco.mjtBias.mjBIAS_AFFINE
            gain_rel = m.actuator_gear[self._act, 0] / self._base["dac_gain_scale"]
            m.actuator_biasprm[self._act, 0] = offset / gain_rel - self._base["dac_offset_nm"]
        mujoco.mj_setConst(m, mujoco.MjData(m))  # MuJoCo 4 bakes armature into constants at compile
        return m

    def predict(self, xs: np.ndarray) -> np.ndarray:
        """Velocities (len(xs), nseg, h, 3), rad/s, for each row of log scales ``xs``."""
        xs = np.atleast_2d(xs)
        nseg = len(self.starts)
        models = [self.model_for(x) for x in xs]
        try:
            _, vel = self.plant.replay(self.restarts, models)
        except ValueError:  # a diverged candidate: score it as very bad, one model at a time
            vel = np.concatenate([self._replay_or_bad(m) for m in models])
        self.evaluations += len(xs)
        vel = np.where(np.isfinite(vel), vel, 1e6)
        return vel.reshape(len(xs), nseg, self.h, 3)

    def _replay_or_bad(self, model: mujoco.MjModel) -> np.ndarray:
        try:
            return self.plant.replay(self.restarts, [model])[1]
        except ValueError:
            return np.full((len(self.starts), self.h, 3), 1e6)

    def residual_of(self, pred: np.ndarray) -> np.ndarray:
        """Flattened scaled residuals from predictions (nseg, h, 3)."""
        k = list(self.score_motors)
        return ((pred[..., k] - self.target[..., k]) / self.scale[k]).ravel()

    def residual(self, x: np.ndarray) -> np.ndarray:
        """Scaled velocity residual at log scales x."""
        return self.residual_of(self.predict(x)[0])

    def jacobian(self, x: np.ndarray, step: float = 1e-3) -> np.ndarray:
        """Forward-difference Jacobian of ``residual`` in one batched rollout."""
        xs = np.vstack([x, x + step * np.eye(len(x))])
        pred = self.predict(xs)
        r0 = self.residual_of(pred[0])
        return np.column_stack([(self.residual_of(pred[i + 1]) - r0) / step for i in range(len(x))])

    def params_for(self, x: np.ndarray) -> TwinParams:
        """TwinParams with the fitted scales (absolute: scale of the MJCF value)."""
        kw = {f: tuple(float(v) for v in self._value(f, x[3 * i : 3 * i + 3])) for i, f in enumerate(self.fields)}
        return replace(self.base, **kw)

    def r2(self, x: np.ndarray) -> list[float]:
        """Velocity R^2 per motor of the 100 ms predictions at x."""
        pred = self.predict(x)[0]
        return [r_squared(self.target[:, :, k].ravel(), pred[:, :, k].ravel()) for k in range(3)]

    def scores(self, x: np.ndarray) -> dict:
        """R^2 and skill over persistence per motor of the predictions at x, and persistence's R^2."""
        pred = self.predict(x)[0]
        t = self.target
        return {"r2": [r_squared(t[:, :, k].ravel(), pred[:, :, k].ravel()) for k in range(3)],
                "skill": [skill(t[:, :, k], pred[:, :, k], self.held[:, :, k]) for k in range(3)],
                "persistence_r2": [r_squared(t[:, :, k].ravel(), self.held[:, :, k].ravel()) for k in range(3)]}


def start_point(x0: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Where the fit starts: ``x0`` clipped just inside the box bounds (log-space parameters)."""
    return np.clip(x0, lo + 1e-9, hi - 1e-9)


def fit_scipy(problem: PlantProblem, x0: np.ndarray | None = None, max_nfev: int = 60) -> tuple[np.ndarray, dict]:
    """least_squares (trf, box bounds in log space) with the batched Jacobian."""
    from scipy.optimize import least_squares

    x0 = problem.x0() if x0 is None else x0
    lo, hi = problem.bounds()
    start_evals, t0 = problem.evaluations, time.perf_counter()
    sol = least_squares(problem.residual, start_point(x0, lo, hi), jac=lambda x: problem.jacobian(x),
                        bounds=(lo, hi), method="trf", max_nfev=max_nfev, x_scale=1.0)
    info = {"cost": float(2 * sol.cost), "evaluations": problem.evaluations - start_evals,
            "wall_s": time.perf_counter() - t0, "status": int(sol.status), "message": str(sol.message),
            "nfev": int(sol.nfev)}
    return sol.x, info


def bootstrap(problem_factory, x_hat: np.ndarray, nseg: int, n_boot: int, seed: int = 0,
              max_nfev: int = 15) -> np.ndarray:
    """Refit on ``n_boot`` resamples (with replacement) of the fit part's segments, from x_hat."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_boot):
        problem = problem_factory(rng.integers(0, nseg, nseg))
        x, _ = fit_scipy(problem, x_hat, max_nfev=max_nfev)
        out.append(x)
    return np.array(out)


_SYSID_TARGET = {"rotor_inertia_scale": "armature", "motor_friction_scale": "frictionloss",
                 "motor_viscous_scale": "damping"}


def fit_sysid(problem: PlantProblem, max_iters: int = 30) -> tuple[np.ndarray, dict]:
    """The same problem through ``mujoco.sysid``: one ModelSequences of the 100 ms segments,
    parameters set on the MjSpec (recompiled per evaluation), MuJoCo's box-constrained
    Gauss-Newton (``optimizer="mujoco"``). Scales of inertia, Coulomb and viscous friction
    only (an actuator offset has no sysid modifier here). Returns the solution in the
    problem's coordinates and the budget; the cost is re-scored on ``problem.residual``."""
    # the package's __init__ also imports its report builder (matplotlib, plotly): go to its parts
    from mujoco.sysid._src import optimize as sysid_optimize
    from mujoco.sysid._src import parameter as sysid_parameter
    from mujoco.sysid._src import residual as sysid_residual
    from mujoco.sysid._src import timeseries as sysid_timeseries
    from mujoco.sysid._src import trajectory as sysid_trajectory

    from twin.model import build_mjcf
    from twin.transmission import MOTORS

    if tuple(problem.fields) != tuple(_SYSID_TARGET):
        raise ValueError(f"fit_sysid fits {tuple(_SYSID_TARGET)}, the problem frees {problem.fields}")
    spec = mujoco.MjSpec.from_string(build_mjcf("unloaded", problem.base).to_xml_string())
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    names = [f"{MOTORS[k]}_vel" for k in _P]
    for k, name in zip(_P, names):
        spec.add_sensor(name=name, type=mujoco.mjtSensor.mjSENS_JOINTVEL, objtype=mujoco.mjtObj.mjOBJ_JOINT,
                        objname=MOTORS[k])
    params = sysid_parameter.ParameterDict()
    lo, hi = problem.bounds()
    x0 = problem.x0()
    for i, f in enumerate(problem.fields):
        for k in _P:
            j = 3 * i + k
            base_value = problem._base[f][k] / np.exp(x0[j])  # the MJCF value (scale 1)

            def modifier(s, p, joint=MOTORS[k], attr=_SYSID_TARGET[f], v=base_value):
                value = float(np.exp(p.value[0]) * v)
                current = getattr(s.joint(joint), attr)
                if np.ndim(current):  # MjSpec keeps joint damping as an array (first entry: linear)
                    current = np.array(current, float)
                    current[0] = value
                    value = current
                setattr(s.joint(joint), attr, value)

            params.add(sysid_parameter.Parameter(f"{f}_{k}", nominal=float(x0[j]), min_value=float(lo[j]),
                                       max_value=float(hi[j]), modifier=modifier))
    h = problem.h
    t_ctrl = np.arange(h) * TICK
    t_sens = (np.arange(h) + 1) * TICK
    model = spec.compile()
    ctrl_ts = [sysid_timeseries.TimeSeries(t_ctrl, c) for c in problem.ctrl]
    sens_ts = [sysid_timeseries.TimeSeries.from_names(t_sens, y, model) for y in problem.target]
    seqs = sysid_trajectory.ModelSequences("raven2_dac", spec, [f"seg{s}" for s in problem.starts], list(problem.state0),
                                ctrl_ts, sens_ts)
    scale = problem.scale

    def same_residual(_params, pred, measured, _model, _return_all, state=None):
        # sysid's default divides each sequence by its own data norm (a still segment divides by
        # zero): score the error as PlantProblem does, each motor over its recorded velocity SD
        n = min(len(pred.data), len(measured.data))
        return ((pred.data[:n] - measured.data[:n]) / scale).ravel(), pred, measured

    calls = {"n": 0}
    inner = sysid_residual.build_residual_fn(models_sequences=[seqs], modify_residual=same_residual)

    def counted(x, p, **kw):
        calls["n"] += 1 if np.ndim(x) == 1 else np.shape(x)[1]
        return inner(x, p, **kw)

    t0 = time.perf_counter()
    opt, _ = sysid_optimize.optimize(initial_params=params, residual_fn=counted, optimizer="mujoco", verbose=False,
                            max_iters=max_iters)
    wall = time.perf_counter() - t0
    x = opt.as_vector()
    r = problem.residual(x)
    return x, {"cost": float(r @ r), "evaluations": calls["n"], "wall_s": wall}


#: The shipped plant fit's free parameters. The DAC gain stays at the facts' value: it trades
#: against inertia and friction (only gravity, itself modelled, separates them), and freeing it
#: sent it to 5.4x on the elbow with every other elbow value scaled alongside (see README).
FIT_FIELDS = ("rotor_inertia_scale", "motor_friction_scale", "motor_viscous_scale", "dac_offset_nm")


def persistence_r2(rec: DacRecording, rows: tuple[int, int]) -> list[float]:
    """R^2 of holding each restart's recorded velocity for 100 ms: the baseline a twin must beat."""
    h = int(round(HORIZON_S / TICK))
    idx = np.arange(rows[0] + 1, rows[1])
    held = rec.mvel[((idx - 1 - rows[0]) // h) * h + rows[0]]
    a = rec.mvel[idx]
    return [r_squared(a[:, k], held[:, k]) for k in range(3)]


class StackedProblem:
    """Two horizons' residuals on the same parameters (the second weighted to count as much as
    the first): ``fit_scipy`` accepts it like a PlantProblem."""

    def __init__(self, short: PlantProblem, long: PlantProblem) -> None:
        self.short, self.long = short, long
        self.w = float(np.sqrt(short.target.size / long.target.size))

    def __getattr__(self, name: str):
        return getattr(self.short, name)

    @property
    def evaluations(self) -> int:
        return self.short.evaluations + self.long.evaluations

    def residual(self, x: np.ndarray) -> np.ndarray:
        return np.r_[self.short.residual(x), self.w * self.long.residual(x)]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return np.vstack([self.short.jacobian(x), self.w * self.long.jacobian(x)])


def run_fit(rec: DacRecording, base: TwinParams | None = None, n_boot: int = 10, seed: int = 0,
            compare_sysid: bool = False, max_nfev: int = 50,
            long_horizon_s: float | None = None, fixed: dict | None = None,
            limits: dict[str, dict[int, tuple[float, float]]] | None = None, rig: str = DEFAULT_RIG,
            tool_pd: bool = True, command: str | None = None,
            score_motors: tuple[int, ...] = (0, 1, 2), fit_fields: tuple[str, ...] = FIT_FIELDS) -> tuple[TwinParams, dict]:
    """Fit FIT_FIELDS on the fit part, bootstrap their spread, optionally compare mujoco.sysid on
    the inertia/friction/viscous sub-problem. ``long_horizon_s`` adds restarts at that period
    to the residual (weighted equally); ``fixed`` holds named fields at given per-motor values
    (a profile). The replay runs ``rig`` with the tool motors under their PD (``tool_pd``); the
    returned parameters keep ``base``'s own rig name. Returns the fitted parameters and a report."""
    base = replace(base or TwinParams(), **{k: tuple(float(v) for v in vals) for k, vals in (fixed or {}).items()})
    fields = tuple(f for f in fit_fields if f not in (fixed or {}))
    n = len(rec.time)
    split = split_row(n, FIT_FRACTION_DAC)
    kw = {"rig": rig, "tool_pd": tool_pd, "score_motors": tuple(score_motors)}
    problem = PlantProblem(rec, base, fields, limits=limits, **kw)
    held_problem = PlantProblem(rec, base, fields, rows=(split, n), limits=limits, **kw)
    objective = problem if long_horizon_s is None else StackedProblem(
        problem, PlantProblem(rec, base, fields, horizon_s=long_horizon_s, limits=limits, **kw))
    lo, hi = objective.bounds()
    r0 = objective.residual(start_point(problem.x0(), lo, hi))  # the cost where the fit starts (inside the bounds)
    x, info = fit_scipy(objective, problem.x0(), max_nfev=max_nfev)
    fitted = problem.params_for(x)
    nseg = len(problem.starts)
    boot = bootstrap(lambda seg: PlantProblem(rec, base, fields, segments=seg, limits=limits, **kw), x, nseg, n_boot, seed) \
        if n_boot > 0 else np.empty((0, len(x)))
    lo, hi = problem.bounds()
    values = {}
    for i, f in enumerate(fields):
        sl = slice(3 * i, 3 * i + 3)
        v = problem._value(f, x[sl])
        b = problem._value(f, boot[:, sl]) if len(boot) else np.empty((0, 3))
        values[f] = {"value": v.tolist(),
                     "bootstrap_p5": np.percentile(b, 5, axis=0).tolist() if len(b) else None,
                     "bootstrap_p95": np.percentile(b, 95, axis=0).tolist() if len(b) else None,
                     "at_bound": [bool(x[j] <= lo[j] + 1e-3 or x[j] >= hi[j] - 1e-3) for j in range(sl.start, sl.stop)]}
    tw = problem.plant.twin
    absolute = {"rotor_inertia_kg_m2_shaft": (problem.model_for(x).dof_armature[tw.dof_rotor[_P]]).tolist(),
                "motor_coulomb_nm_shaft": (problem.model_for(x).dof_frictionloss[tw.dof_rotor[_P]]).tolist(),
                "motor_viscous_nm_s_per_rad_shaft": (problem.model_for(x).dof_damping[tw.dof_rotor[_P]]).tolist(),
                "dac_offset_nm_capstan": list(fitted.dac_offset_nm)}
    report = {"fit_rows": [1, split], "held_out_rows": [split + 1, n], "segments": nseg,
              "horizons_s": [HORIZON_S] + ([long_horizon_s] if long_horizon_s else []),
              "fields": list(fields), "fixed": fixed or {},
              "limits": {f: {str(k): list(v) for k, v in d.items()} for f, d in (limits or {}).items()},
              "cost_start": float(r0 @ r0), "scipy": info, "values": values,
              "absolute": absolute, "bootstrap": {"resamples": n_boot, "seed": seed,
                                                  "unit": "100 ms segments of the fit part, with replacement"},
              "rig": problem.rig, "tool_pd": tool_pd, "score_motors": list(score_motors),
              "persistence_r2_fit": persistence_r2(rec, (0, split)),
              "persistence_r2_held_out": persistence_r2(rec, (split, n)),
              "start_scores": {"fit": problem.scores(problem.x0()), "held_out": held_problem.scores(problem.x0())},
              "scores": {"fit": problem.scores(x), "held_out": held_problem.scores(x)},
              "fit_r2": problem.r2(x)}
    if compare_sysid:
        if problem.plant.rig.state_filter or tool_pd or problem.plant.rig.latency_ticks:
            raise ValueError(f"--compare-sysid rolls out the plant alone (no filter, latency or tool PD): use "
                             f"--rig legacy --no-tool-pd, not rig {problem.rig}{' with the tool PD' if tool_pd else ''}")
        sub_fields = tuple(_SYSID_TARGET)
        sub = PlantProblem(rec, base, sub_fields, **kw)
        xs, info_scipy = fit_scipy(sub, max_nfev=max_nfev)
        held = PlantProblem(rec, base, sub_fields, rows=(split, n), **kw)
        xm, info_mj = fit_sysid(sub)
        report["optimizer_comparison"] = {
            "problem": f"{sub_fields}, 9 parameters, same residual and start",
            "scipy_least_squares": {**info_scipy, "held_out_r2": held.r2(xs), "x": xs.tolist()},
            "mujoco_sysid": {**info_mj, "held_out_r2": held.r2(xm), "x": xm.tolist()}}
    record = dict(base.calibration)
    src = f"real recording data/uiuc_raven2_sim/dac_mvel_mpos.txt (fit, rows 1-{split})"
    if long_horizon_s:
        src += f", restarts every {HORIZON_S} s and {long_horizon_s} s"
    record.update({
        "plant_fit": "calibration.plantfit.run_fit (python -m experiments.cli.plantfit)",
        "plant_fit_rig": (f"replayed on the {problem.rig} rig (its state filter, latency and clips"
                          + (", the tool motors under their PD" if tool_pd else ", tool motors unpowered") + "); "
                          f"these parameters name rig {base.rig!r}"),
        "plant_fit_command": command,
        "sources": {
            "gains.kp, gains.kd, gains.ki": "facts (the robot's parameter file, facts s.3)",
            "dac_gain_scale": "facts (s.3, 2.706e-4 Nm per count; test_joint123.csv's tau is -2.707e-4 Nm x DAC); "
                              "not identified separately from inertia and friction",
            "cable stiffness and damping": "facts (s.4, Alemzadeh 'tuned')" + (
                "; the positioning cables' stiffness scaled by cable_stiffness_scales (fitted)"
                if "cable_stiffness_scales" in fields else
                "; the 1 kHz motor velocity does not constrain them (cable modes above 30 Hz)"),
            **{f: src for f in fields}, **{f: "held fixed (profile)" for f in (fixed or {})},
            "link masses, link friction, rotor of the tool motors": "facts / models/README.md",
            "creep": "not refitted on this plant (TwinParams() defaults)",
        },
        "plant_fit_cost": info["cost"],
        "plant_fit_limits": {f"{f}[motor {k}]": [lo_, hi_] for f, d in (limits or {}).items() for k, (lo_, hi_) in d.items()},
        "plant_fit_at_bound": {f: values[f]["at_bound"] for f in fields},
    })
    return replace(fitted, calibration=record), report
