"""Each question of the assignment as data: the runs it makes and how to run one.

A :class:`Run` says which vehicle, controller, trajectory, settings and
horizon; :func:`execute` simulates it and computes its metrics, and
:func:`execute_seeds` does so for several seeds as one batch. For each question,
``all_runs_2d(q)`` / ``all_runs_3d(q)`` list every experiment of SPEC section 5
in the assignment's order, and ``q2_2d`` ... ``q3_3d`` build the single run that
the command-line variant options describe.
"""
import math
from dataclasses import dataclass, field

import numpy as np

from .. import metrics
from ..quadrotor import Quadrotor
from ..quadrotor_2d import Quadrotor_2D
from .simulation import CONTROLLERS, simulate
from ..trajectories import (Figure8, FlatFeedforward, NaiveLine, RestToRest, Setpoint, Spiral,
                           WithoutTerms, YawRamp)

DEFAULT_SEED = 0
AXES = {"2d": ("x", "y"), "3d": ("x", "y", "z")}
GAIN_NAMES = ("K_P", "K_D", "K_Ptau", "K_Dtau")

# Gain sets (K_P, K_D, K_Ptau, K_Dtau) compared in the questions.
GAINS_2D = {"tuned": (6.0, 4.0, 150.0, 25.0), "soft": (2.0, 2.0, 40.0, 10.0)}
GAINS_3D = {"soft": (2.0, 2.0, 50.0, 12.0), "tuned": (6.0, 4.0, 150.0, 25.0),
            "stiff": (10.0, 6.0, 200.0, 30.0)}
KI_VALUES = (1.0, 3.0, 10.0)      # integral gains of B-3 (stable while K_I < K_P K_D)
BEST_KI = 3.0                     # lowest spiral RMSE of the three (checked by a test)
CONSTANT_DISTURBANCE = (0.5, 0.5, 1.0)   # m/s^2
LQR_Q = Quadrotor_2D.DEFAULT_Q
LQR_R = Quadrotor_2D.DEFAULT_R


def constant_disturbance(t):
    """d = [0.5, 0.5, 1.0] m/s^2."""
    return np.broadcast_to(np.array(CONSTANT_DISTURBANCE), np.shape(t) + (3,))


def time_variant_disturbance(t):
    """d(t) = [0.5, sin t, cos(sqrt(2) t)] m/s^2."""
    t = np.asarray(t, dtype=float)
    return np.stack([0.5 + 0 * t, np.sin(t), np.cos(math.sqrt(2) * t)], axis=-1)


DISTURBANCES = {"none": None, "constant": constant_disturbance, "time": time_variant_disturbance}


@dataclass
class Run:
    """One simulation of a question.

    ``params`` are what the table and JSON show (the parameters that differ),
    ``settings`` the vehicle attributes set before the run (gains, weights,
    initial angle, ...).
    """
    question: int
    variant: str
    vehicle: str                      # "2d" or "3d"
    controller: str                   # "cascaded", "lqr", "integral", "l1"
    trajectory: object
    total_time: float
    params: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    disturbance: str = "none"


@dataclass
class Result:
    run: Run
    log: object
    metrics: dict                     # None entries when diverged

    @property
    def diverged(self):
        return self.log.diverged


@dataclass
class Summary:
    """What a table row and a JSON entry show: one run, or several seeds of it."""
    run: Run
    metrics: dict                     # one run's metrics, or their means over seeds
    std: dict = None                  # standard deviations over seeds (None for one run)
    n_seeds: int = 1
    n_diverged: int = 0
    diverged: str = None              # the message, when every run diverged

    def as_json(self):
        entry = {"question": self.run.question, "variant": self.run.variant,
                 "params": self.run.params, "metrics": self.metrics,
                 "diverged": self.diverged}
        if self.n_seeds > 1:
            entry.update(metrics_std=self.std, seeds=self.n_seeds, seeds_diverged=self.n_diverged)
        return entry


def summarize(result):
    """The :class:`Summary` of one scalar :class:`Result`."""
    return Summary(result.run, result.metrics, diverged=result.diverged,
                   n_diverged=int(result.diverged is not None))


def execute_seeds(run, n_seeds, seed=DEFAULT_SEED, noise=True):
    """``n_seeds`` noisy copies of ``run`` as one batch; metrics as mean and std."""
    from .batch import batch_metrics, make_batch, simulate_batch
    batch = make_batch(run, n_seeds, seed)
    if not noise:
        batch.sigma_t = batch.sigma_r = 0.0
    return summarize_copies(run, batch_metrics(run, simulate_batch(run, n_seeds, batch=batch)))


def summarize_copies(run, per_copy):
    """The :class:`Summary` of several copies' metrics (``None`` for a diverged copy)."""
    mean, std, n_ok = metrics.aggregate(per_copy)
    n = len(per_copy)
    if n_ok == 0:
        return Summary(run, null_metrics(AXES[run.vehicle]), None, n, n,
                       f"all {n} seeds diverged")
    return Summary(run, mean, std, n, n - n_ok)


def make_robot(run, seed, noise=True):
    """The vehicle of ``run``, reset with ``seed`` and configured by ``run.settings``."""
    robot = Quadrotor_2D(seed) if run.vehicle == "2d" else Quadrotor(seed)
    if not noise:
        robot.sigma_t = robot.sigma_r = 0.0
    if run.controller in ("integral", "l1"):
        robot.adaptive = run.controller
    for name, value in run.settings.items():
        setattr(robot, name, value)
    return robot


def null_metrics(axes):
    nothing = {name: None for name in axes}
    return {"rise_time": dict(nothing), "overshoot_pct": dict(nothing),
            "rmse": {**nothing, "combined": None}, "energy": None, "saturation": None,
            "peak_attitude": None}


def execute(run, seed=DEFAULT_SEED, noise=True):
    """Simulate ``run`` and compute its metrics. Returns a :class:`Result`."""
    robot = make_robot(run, seed, noise)
    log = simulate(robot, CONTROLLERS[run.vehicle, run.controller], run.trajectory,
                   run.total_time, DISTURBANCES[run.disturbance])
    axes = AXES[run.vehicle]
    if log.diverged:
        return Result(run, log, null_metrics(axes))
    m = metrics.run_metrics(log.t, log.p, log.ref.p, log.u, axes,
                            run.trajectory.step_target, log.u_cmd, **metrics.attitude_signals(log))
    return Result(run, log, m)


def gains_dict(gains):
    return dict(zip(GAIN_NAMES, (float(g) for g in gains)))


def _fmt(values):
    """'[1, 0.5]': how a vector reads in tables and variant names."""
    return "[" + ", ".join(f"{v:g}" for v in values) + "]"


def _vec(values):
    """A vector parameter as JSON-friendly floats."""
    return [float(v) for v in values]


def param_text(value):
    """A parameter as a table cell: vectors as '[6, 4, 150, 25]', numbers with %g."""
    if isinstance(value, (list, tuple)):
        return _fmt(value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def slug(text):
    """A file-name-safe variant name: "setpoint_[1, 0.5]" -> "setpoint_1_0.5"."""
    out = "".join(c if c.isalnum() or c in ".-" else "_" for c in str(text))
    return "_".join(part for part in out.split("_") if part)


# ------------------------------------------------------------------ 2D runs
def run_2d_cascaded(question, variant, trajectory, gains, total_time, **params):
    return Run(question, variant, "2d", "cascaded", trajectory, total_time,
               params={"controller": "cascaded", **params, "gains": _vec(gains)},
               settings=gains_dict(gains))


def q2_2d(setpoint=(1.0, 1.0), gains=GAINS_2D["tuned"], total_time=2 * math.pi, name=None):
    variant = name or slug(f"setpoint_{_fmt(setpoint)}_gains_{_fmt(gains)}")
    return run_2d_cascaded(2, variant, Setpoint(setpoint), gains, total_time,
                           setpoint=_vec(setpoint))


def q3_2d(controller="lqr", setpoint=(1.0, 1.0), Q=LQR_Q, R=LQR_R, theta0=0.0,
          gains=GAINS_2D["tuned"], total_time=2 * math.pi, name=None):
    params = {"controller": controller, "setpoint": _vec(setpoint), "theta0": round(theta0, 4)}
    settings = {"theta": float(theta0)}
    if controller == "lqr":
        params.update(Q=_vec(Q), R=_vec(R))
        settings.update(Q_lqr=np.asarray(Q, dtype=float), R_lqr=np.asarray(R, dtype=float))
    else:
        params["gains"] = _vec(gains)
        settings.update(gains_dict(gains))
    variant = name or slug("_".join(f"{k}_{param_text(v)}" for k, v in params.items()))
    return Run(3, variant, "2d", controller, Setpoint(setpoint), total_time, params, settings)


def q4_2d(no_ad=False, no_vd=False, gains=GAINS_2D["tuned"], total_time=2 * math.pi,
          name=None):
    dropped = ("a",) * no_ad + ("v",) * no_vd
    reference = "full" if not dropped else "without " + " and ".join(f"{x}_d" for x in dropped)
    trajectory = WithoutTerms(Figure8(), dropped) if dropped else Figure8()
    variant = name or slug("figure8_" + reference)
    return run_2d_cascaded(4, variant, trajectory, gains, total_time, reference=reference)


def q5_2d(reference="poly", feedforward="flat", total_time=2 * math.pi,
          gains=GAINS_2D["tuned"], name=None):
    base = RestToRest(total_time) if reference == "poly" else NaiveLine(total_time)
    trajectory = FlatFeedforward(base, Quadrotor_2D().g) if feedforward == "flat" else base
    variant = name or slug(f"{reference}_{feedforward}_T{total_time:.3g}")
    return run_2d_cascaded(5, variant, trajectory, gains, total_time, reference=reference,
                           feedforward=feedforward, T=round(total_time, 4))


def all_runs_2d(question):
    """Every experiment of one 2D question (SPEC section 5), in the assignment's order."""
    if question == 2:
        return [q2_2d(sp, GAINS_2D[g], name=f"setpoint_{tag}_{g}")
                for g in ("tuned", "soft") for sp, tag in (((1.0, 1.0), "1_1"), ((1.0, 0.0), "1_0"))]
    if question == 3:
        Q_pos = tuple(q * 10 if i < 4 else q for i, q in enumerate(LQR_Q))
        Q_att = tuple(q * 10 if i >= 4 else q for i, q in enumerate(LQR_Q))
        return [
            q3_2d(setpoint=(1.0, 1.0), name="lqr_setpoint_1_1"),
            q3_2d(setpoint=(1.0, 0.0), name="lqr_setpoint_1_0"),
            q3_2d(R=tuple(0.1 * r for r in LQR_R), name="lqr_R_x0.1"),
            q3_2d(R=tuple(10 * r for r in LQR_R), name="lqr_R_x10"),
            q3_2d(Q=Q_pos, name="lqr_Q_pos_vel_x10"),
            q3_2d(Q=Q_att, name="lqr_Q_theta_omega_x10"),
            q3_2d(theta0=math.pi / 3, name="lqr_theta0_pi_3"),
            q3_2d(controller="cascaded", theta0=math.pi / 3, name="cascaded_theta0_pi_3"),
        ]
    if question == 4:
        return [q4_2d(), q4_2d(no_ad=True), q4_2d(no_ad=True, no_vd=True)]
    if question == 5:
        return [q5_2d(ref, ff, T) for T in (2 * math.pi, 2.0)
                for ref, ff in (("poly", "flat"), ("naive", "zero"), ("poly", "zero"))]
    raise ValueError(f"question must be 2..5 for 2d.py, got {question}")


# ------------------------------------------------------------------ 3D runs
def _trajectory_3d(task, yaw, total_time):
    yaw_d = YawRamp(math.pi / 3, total_time) if yaw == "ramp" else 0.0
    return Setpoint((1.0, 1.0, 1.0), yaw_d) if task == "setpoint" else Spiral(yaw_d)


def q2_3d(task="setpoint", yaw="zero", gains=GAINS_3D["tuned"], total_time=3 * math.pi,
          name=None):
    variant = name or slug(f"{task}_yaw_{yaw}_gains_{_fmt(gains)}")
    return Run(2, variant, "3d", "cascaded", _trajectory_3d(task, yaw, total_time), total_time,
               params={"task": task, "yaw": yaw, "gains": _vec(gains)},
               settings=gains_dict(gains))


def q3_3d(task="setpoint", controller="integral", disturbance="constant", ki=BEST_KI,
          A_s=-0.5, lpf_alpha=0.3, gains=GAINS_3D["tuned"], total_time=3 * math.pi,
          name=None):
    params = {"task": task, "disturbance": disturbance, "controller": controller}
    settings = gains_dict(gains)
    if controller == "integral":
        params["K_I"] = ki
        settings["K_I"] = ki
    elif controller == "l1":
        params.update(A_s=A_s, lpf_alpha=lpf_alpha)
        settings.update(A_s=A_s, lpf_alpha=lpf_alpha)
    params["gains"] = _vec(gains)
    variant = name or slug("_".join(f"{k}_{param_text(v)}" for k, v in params.items()))
    return Run(3, variant, "3d", controller, _trajectory_3d(task, "zero", total_time),
               total_time, params, settings, disturbance)


def all_runs_3d(question):
    """Every experiment of one 3D question (SPEC section 5), in the assignment's order."""
    if question == 2:
        return ([q2_3d("setpoint", yaw, name=f"setpoint_yaw_{yaw}") for yaw in ("zero", "ramp")]
                + [q2_3d("spiral", "zero", GAINS_3D[g], name=f"spiral_{g}") for g in GAINS_3D]
                + [q2_3d("spiral", "ramp", name="spiral_yaw_ramp")])
    if question == 3:
        return ([q3_3d(task, "integral", "constant", ki, name=f"{task}_constant_ki_{ki:g}")
                 for task in ("setpoint", "spiral") for ki in KI_VALUES]
                + [q3_3d(task, c, "time", name=f"{task}_time_{c}")
                   for task in ("setpoint", "spiral") for c in ("integral", "l1")])
    raise ValueError(f"question must be 2..3 for quadrotor.py, got {question}")
