"""The assignment's questions as data, and how a run is executed.

For each script and question: its text and the variant options it accepts
(:data:`QUESTIONS`), every experiment of SPEC section 5 in the assignment's
order (:func:`all_runs_2d`, :func:`all_runs_3d`), and the builders ``q2_2d`` ...
``q3_3d`` that make the single run a set of variant options describes
(keyword = option name). Question 1 is :func:`model_printout`.

:func:`execute` simulates one :class:`~aerial_mobility.course.runs.Run` and
computes its metrics; :func:`execute_seeds` does so for several seeds as one
batch. A :class:`Summary` is what a table row and a JSON entry show.
"""
import functools
import math
import sys
from dataclasses import dataclass, replace

import numpy as np

from .. import metrics
from ..validation import MAX_TOTAL_TIME
from .runs import CONTROLLERS as CONTROLLER_NAMES
from .runs import (AXES, BEST_KI, CONSTANT_DISTURBANCE, DEFAULT_SEED, DISTURBANCES,  # noqa: F401
                   GAIN_NAMES, GAINS_2D, GAINS_3D, KI_VALUES, L1_DEFAULTS, LQR_Q, LQR_R,
                   MAX_VARIANT, Run,
                   VEHICLES, constant_disturbance, make_robot, null_metrics, slug,
                   time_variant_disturbance)
from .simulation import CONTROLLERS, simulate

SCRIPT = {"2d": "2d.py", "3d": "quadrotor.py"}

#: Per script and question: the text (``--help``, table headings, the report) and the
#: variant options it accepts (the builder's keywords).
QUESTIONS = {
    "2d": {
        1: ("A-1 model: print pos, vel, theta, omega after steps 0, 10, 20 for "
            "u = [0.019, 0.023] g with noise off", ()),
        2: ("A-2 cascaded control: setpoints [1, 1] and [1, 0], with two gain sets",
            ("setpoint", "gains", "total_time")),
        3: ("A-3 LQR: setpoints [1, 1] and [1, 0]; R scaled by 0.1 and 10; the Q weight of "
            "pos/vel against theta/omega changed; theta0 = pi/3 against cascaded control",
            ("controller", "setpoint", "Q", "R", "theta0", "gains", "total_time")),
        4: ("A-4 figure-8 tracking; then without a_d; then without a_d and v_d",
            ("no_ad", "no_vd", "gains", "total_time")),
        5: ("A-5 polynomial rest-to-rest trajectory with flatness feed-forward, at total_time "
            "2 pi and 2, against the naive reference and against omega_d = tau_d = 0",
            ("reference", "feedforward", "total_time", "gains")),
    },
    "3d": {
        1: ("B-1 model: print pos, vel, quaternion, omega after steps 0, 10, 20 for "
            "u = [0.006, 0.008, 0.010, 0.012] g with noise off", ()),
        2: ("B-2 cascaded control: setpoint [1, 1, 1] with yaw_d = 0 and yaw_d = "
            "(t/total_time) pi/3; the spiral with three gain sets and with the yaw ramp",
            ("task", "yaw", "gains", "total_time")),
        3: ("B-3 adaptive control: constant disturbance [0.5, 0.5, 1.0] with integral control "
            "at three K_I (setpoint and spiral); time-variant disturbance [0.5, sin t, "
            "cos(sqrt(2) t)] with the best K_I and with L1 adaptive control",
            ("task", "controller", "disturbance", "ki", "A_s", "lpf_alpha", "gains",
             "total_time")),
    },
}

@dataclass(frozen=True)
class Option:
    """A variant option: the builder keyword it feeds, in the assignment's words."""
    help: str
    count: int = 1                # number of values; 0 for a switch
    names: str = ""               # the values' names, for messages
    choices: tuple = ()
    metavar: str = None


def variant_options(vehicle):
    """The variant options of one script's questions (dest -> :class:`Option`)."""
    gains = " ".join(f"{g:g}" for g in (GAINS_2D if vehicle == "2d" else GAINS_3D)["tuned"])
    return {
        "setpoint": Option("setpoint position [x y] (m); default 1 1", 2, "X Y", metavar="X"),
        "gains": Option("gains K_P K_D K_Ptau K_Dtau (1/s^2, 1/s, 1/s^2, 1/s; hint ranges 1-10 "
                        f"and 10-200; default {gains})", 4, "KP KD KPtau KDtau", metavar="K"),
        "Q": Option("LQR state weights, diagonal of Q for [x y vx vy theta omega]; default "
                    + " ".join(f"{q:g}" for q in LQR_Q), 6, "6 diagonal values", metavar="q"),
        "R": Option("LQR input weights, diagonal of R for [T/m-g, tau/J]; default "
                    + " ".join(f"{r:g}" for r in LQR_R), 2, "2 diagonal values", metavar="r"),
        "theta0": Option("initial angle theta0 (rad, |theta0| < pi/2, e.g. pi/3); the question "
                         "compares pi/3", metavar="RAD"),
        "controller": Option("controller", choices=CONTROLLER_NAMES[vehicle]),
        "no_ad": Option("track the figure-8 without the acceleration feed-forward a_d", 0),
        "no_vd": Option("track the figure-8 without the velocity reference v_d", 0),
        "total_time": Option(f"horizon total_time (s), in (0, {MAX_TOTAL_TIME:g}]; default "
                             f"{'2 pi' if vehicle == '2d' else '3 pi'}", metavar="S"),
        "reference": Option("poly: degree-8 rest-to-rest polynomial; naive: p = [t/T, 0]",
                            choices=("poly", "naive")),
        "feedforward": Option("flat: differential-flatness omega_d, tau_d; zero: omega_d = "
                              "tau_d = 0", choices=("flat", "zero")),
        "task": Option("setpoint [1, 1, 1] or the spiral [sin 2t, cos 2t - 1, 0.5 t]",
                       choices=("setpoint", "spiral")),
        "yaw": Option("desired yaw: zero, or the ramp (t/total_time) pi/3",
                      choices=("zero", "ramp")),
        "ki": Option(f"integral gain K_I (1/s^3): d_hat = K_I * integral of (p - p_d) dt "
                     f"(default {BEST_KI:g}); a gain K_sum of the sum form (p - p_d summed "
                     "without dt) is K_I = K_sum / dt = 100 K_sum", metavar="K_I"),
        "disturbance": Option("none; constant [0.5, 0.5, 1.0]; time [0.5, sin t, "
                              "cos(sqrt(2) t)] (m/s^2)", choices=tuple(DISTURBANCES)),
        "A_s": Option("L1 predictor pole a_s < 0 (1/s; A_s = a_s I; default -0.5)",
                      metavar="A_S"),
        "lpf_alpha": Option("L1 low-pass coefficient in [0, 1) (default 0.3)", metavar="ALPHA"),
    }


#: Question 1: the constant input (N) whose state is printed after steps 0, 10 and 20.
PRINTOUT_INPUT = {"2d": np.array([0.019, 0.023]) * 9.81,
                  "3d": np.array([0.006, 0.008, 0.010, 0.012]) * 9.81}
PRINTOUT_FIELDS = {"2d": (("pos", "p"), ("vel", "v"), ("theta", "theta"), ("omega", "omega")),
                   "3d": (("pos", "p"), ("vel", "v"), ("quaternion", "q"), ("omega", "omega"))}


def model_printout(vehicle, out=None):
    """Question 1 as the starter code prints it: 24 asterisks, then the state, three times."""
    out = out or sys.stdout
    robot = VEHICLES[vehicle]()
    robot.sigma_t = robot.sigma_r = 0.0
    for i in range(21):
        robot.dynamics(PRINTOUT_INPUT[vehicle])
        if i % 10 == 0:
            print("*" * 24, file=out)
            for label, name in PRINTOUT_FIELDS[vehicle]:
                print(f"{label}: {getattr(robot, name)}", file=out)


# ------------------------------------------------------------------ results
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


def summarize_copies(run, per_copy):
    """The :class:`Summary` of several copies' metrics (``None`` for a diverged copy)."""
    mean, std, n_ok = metrics.aggregate(per_copy)
    n = len(per_copy)
    if n_ok == 0:
        return Summary(run, null_metrics(AXES[run.vehicle]), None, n, n,
                       f"all {n} seeds diverged")
    return Summary(run, mean, std, n, n - n_ok)


def execute(run, seed=DEFAULT_SEED, noise=True):
    """Simulate ``run`` and compute its metrics. Returns a :class:`Result`."""
    robot = make_robot(run, seed, noise)
    log = simulate(robot, CONTROLLERS[run.vehicle, run.controller], run.trajectory,
                   disturbance=DISTURBANCES[run.disturbance])
    axes = AXES[run.vehicle]
    if log.diverged:
        return Result(run, log, null_metrics(axes))
    return Result(run, log, log.metrics(axes, run.trajectory.step_target))


def execute_seeds(run, n_seeds, seed=DEFAULT_SEED, noise=True):
    """``n_seeds`` noisy copies of ``run`` as one batch; metrics as mean and std."""
    from .batch import batch_metrics, make_batch, simulate_batch
    batch = make_batch(run, n_seeds, seed)
    if not noise:
        batch.sigma_t = batch.sigma_r = 0.0
    return summarize_copies(run, batch_metrics(run, simulate_batch(run, n_seeds, batch=batch)))


# ------------------------------------------------------------------ 2D runs
def q2_2d(setpoint=(1.0, 1.0), gains=GAINS_2D["tuned"], total_time=None, name=None):
    return _named(Run(2, "2d", setpoint=setpoint, gains=gains, total_time=total_time,
                      name=name))


def q3_2d(controller="lqr", setpoint=(1.0, 1.0), Q=None, R=None, theta0=0.0, gains=None,
          total_time=None, name=None):
    if controller == "lqr":
        Q, R = Q or LQR_Q, R or LQR_R
    else:
        gains = gains or GAINS_2D["tuned"]
    return _named(Run(3, "2d", controller, setpoint=setpoint, gains=gains, Q=Q, R=R,
                      theta0=theta0, total_time=total_time, name=name))


def q4_2d(no_ad=False, no_vd=False, gains=GAINS_2D["tuned"], total_time=None, name=None):
    dropped = ("a",) * bool(no_ad) + ("v",) * bool(no_vd)
    return _named(Run(4, "2d", path="figure8", dropped=dropped, gains=gains,
                      total_time=total_time, name=name))


def q5_2d(reference="poly", feedforward="flat", total_time=2 * math.pi,
          gains=GAINS_2D["tuned"], name=None):
    return _named(Run(5, "2d", path=reference, feedforward=feedforward, gains=gains,
                      total_time=total_time, name=name))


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
        return [q4_2d(name="figure8_full"), q4_2d(no_ad=True, name="figure8_without_a_d"),
                q4_2d(no_ad=True, no_vd=True, name="figure8_without_a_d_and_v_d")]
    if question == 5:
        return [q5_2d(ref, ff, T, name=f"{ref}_{ff}_T{T:.3g}") for T in (2 * math.pi, 2.0)
                for ref, ff in (("poly", "flat"), ("naive", "zero"), ("poly", "zero"))]
    raise ValueError(f"question must be 2..5 for 2d.py, got {question}")


# ------------------------------------------------------------------ 3D runs
def q2_3d(task="setpoint", yaw="zero", gains=GAINS_3D["tuned"], total_time=None, name=None):
    return _named(Run(2, "3d", path=task, yaw=yaw, gains=gains, total_time=total_time, name=name))


def q3_3d(task="setpoint", controller="integral", disturbance="constant", ki=None, A_s=None,
          lpf_alpha=None, gains=GAINS_3D["tuned"], total_time=None, name=None):
    if controller == "integral" and ki is None:
        ki = BEST_KI
    if controller == "l1":
        A_s = L1_DEFAULTS["A_s"] if A_s is None else A_s
        lpf_alpha = L1_DEFAULTS["lpf_alpha"] if lpf_alpha is None else lpf_alpha
    return _named(Run(3, "3d", controller, path=task, disturbance=disturbance, K_I=ki,
                      A_s=A_s, lpf_alpha=lpf_alpha, gains=gains, total_time=total_time,
                      name=name))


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


#: The single-run builder of each question (keyword arguments = the variant options).
BUILDERS = {("2d", 2): q2_2d, ("2d", 3): q3_2d, ("2d", 4): q4_2d, ("2d", 5): q5_2d,
            ("3d", 2): q2_3d, ("3d", 3): q3_3d}


def question_runs(vehicle, question, options=None, single=False):
    """The runs of a question: all of them, or the one the variant ``options`` describe
    (``single``: that one even without options, e.g. the base run of a sweep)."""
    if not options and not single:
        return all_runs_2d(question) if vehicle == "2d" else all_runs_3d(question)
    return [BUILDERS[vehicle, question](**(options or {}))]


# ------------------------------------------------------------------ names
#: The parameters always in a derived name (the others only where they differ from the
#: question's default run), in the order the name lists them.
NAMED = {("2d", 2): ("setpoint", "gains"), ("2d", 3): ("controller", "setpoint"),
         ("2d", 4): ("reference",), ("2d", 5): ("reference", "feedforward", "T"),
         ("3d", 2): ("task",), ("3d", 3): ("task", "disturbance", "controller")}
MAX_NAME = MAX_VARIANT      # characters (with the horizon): every file name is < 80


def _named(run):
    """``run`` with its :func:`variant_name` (the builders name every run they make; the
    cells of a sweep keep the name of its base run)."""
    return run if run.name else replace(run, name=variant_name(run))


@functools.lru_cache(maxsize=512)
def variant_name(run):
    """The name of a run in tables, JSON and file names, from what was run.

    A run that is one of its question's experiments (the same fields, whatever the
    horizon) gets that experiment's name (``spiral_tuned``), however it was selected;
    any other run a name made of the question's own parameters (:data:`NAMED`) and
    those that differ from the question's default run, e.g. ``setpoint_2_1_tuned`` or
    ``spiral_gains_8_4_150_25`` (:attr:`Run.variant` cuts a long one).
    """
    key = replace(run, name=None, swept=(),
                  **({} if (run.vehicle, run.question) == ("2d", 5) else {"total_time": None}))
    for known in question_runs(run.vehicle, run.question):
        if replace(known, name=None) == key:
            return known.name
    default = BUILDERS[run.vehicle, run.question](name="default").params
    named = NAMED[run.vehicle, run.question]
    parts = []
    for k in named + tuple(k for k in run.params if k not in named):
        value = run.params.get(k)
        if (value is not None and k not in run.swept and k != "total_time"
                and (k in named or value != default.get(k))):
            parts.append(_name_part(run, k, value))
    return slug("_".join(p for p in parts if p))


def _name_part(run, key, value):
    numbers = lambda values: "_".join(f"{v:g}" for v in values)
    if key == "gains":
        sets = GAINS_2D if run.vehicle == "2d" else GAINS_3D
        return next((n for n, g in sets.items() if tuple(value) == g), "gains_" + numbers(value))
    if key == "setpoint":
        return "setpoint_" + numbers(value)
    if key in ("Q", "R"):
        return f"{key}_" + numbers(value)
    if key == "controller" and value == "integral" and run.question == 3 and run.vehicle == "3d":
        return f"ki_{run.K_I:g}"
    if key == "K_I":
        return "" if "controller" in NAMED[run.vehicle, run.question] else f"ki_{value:g}"
    if key == "T":
        return f"T{value:.3g}"
    if key in ("yaw", "theta0"):
        return f"{key}_{value:g}" if key == "theta0" else f"yaw_{value}"
    if key in ("A_s", "lpf_alpha"):
        return f"{'As' if key == 'A_s' else 'alpha'}_{value:g}"
    return str(value).replace(" ", "_")
