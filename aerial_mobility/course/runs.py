"""One simulation of the assignment as typed data, and everything derived from it.

A :class:`Run` names the vehicle, the controller, the reference and the
settings that differ from the vehicle's defaults (gains, LQR weights, L1
parameters, initial angle, disturbance, horizon). From those fields, in this
one place, come the reference trajectory, the vehicle's settings, the
parameters a table row and a JSON entry show, and the variant name used in
tables and file names. A :class:`Run` checks its own fields when it is made;
the vehicle checks the values it owns when the settings are applied
(:func:`make_robot`); both raise :class:`~aerial_mobility.validation.InvalidValue`
naming the field at fault.
"""
import hashlib
import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from ..quadrotor import Quadrotor
from ..quadrotor_2d import Quadrotor_2D
from ..trajectories import (Figure8, FlatFeedforward, NaiveLine, RestToRest, Setpoint, Spiral,
                            WithoutTerms, YawRamp)
from ..validation import InvalidValue, finite_float, in_interval

DEFAULT_SEED = 0
VEHICLES = {"2d": Quadrotor_2D, "3d": Quadrotor}
AXES = {"2d": ("x", "y"), "3d": ("x", "y", "z")}
CONTROLLERS = {"2d": ("cascaded", "lqr"), "3d": ("cascaded", "integral", "l1")}
PATHS = {"2d": ("setpoint", "figure8", "poly", "naive"), "3d": ("setpoint", "spiral")}
DEFAULT_TOTAL_TIME = {"2d": 2 * math.pi, "3d": 3 * math.pi}
GAIN_NAMES = ("K_P", "K_D", "K_Ptau", "K_Dtau")

# Gain sets (K_P, K_D, K_Ptau, K_Dtau) compared in the questions.
GAINS_2D = {"tuned": (6.0, 4.0, 150.0, 25.0), "soft": (2.0, 2.0, 40.0, 10.0)}
GAINS_3D = {"soft": (2.0, 2.0, 50.0, 12.0), "tuned": (6.0, 4.0, 150.0, 25.0),
            "stiff": (10.0, 6.0, 200.0, 30.0)}
KI_VALUES = (1.0, 3.0, 10.0)      # integral gains of B-3 (stable while K_I < K_P K_D)
BEST_KI = 3.0                     # lowest spiral RMSE of the three (checked by a test)
CONSTANT_DISTURBANCE = (0.5, 0.5, 1.0)   # m/s^2
SETPOINT_3D = (1.0, 1.0, 1.0)
MAX_SETPOINT = 1000.0             # m: a setpoint further away is a typo
LQR_Q = Quadrotor_2D.DEFAULT_Q
LQR_R = Quadrotor_2D.DEFAULT_R
L1_DEFAULTS = {"A_s": -0.5, "lpf_alpha": 0.3}


def constant_disturbance(t):
    """d = [0.5, 0.5, 1.0] m/s^2."""
    return np.broadcast_to(np.array(CONSTANT_DISTURBANCE), np.shape(t) + (3,))


def time_variant_disturbance(t):
    """d(t) = [0.5, sin t, cos(sqrt(2) t)] m/s^2."""
    t = np.asarray(t, dtype=float)
    return np.stack([0.5 + 0 * t, np.sin(t), np.cos(math.sqrt(2) * t)], axis=-1)


DISTURBANCES = {"none": None, "constant": constant_disturbance, "time": time_variant_disturbance}

#: The parameters each question's table and JSON show, in this order (None ones are left out).
SHOWN = {
    ("2d", 2): ("controller", "setpoint", "gains"),
    ("2d", 3): ("controller", "setpoint", "theta0", "Q", "R", "gains"),
    ("2d", 4): ("controller", "reference", "gains"),
    ("2d", 5): ("controller", "reference", "feedforward", "T", "gains"),
    ("3d", 2): ("task", "yaw", "gains"),
    ("3d", 3): ("task", "disturbance", "controller", "K_I", "A_s", "lpf_alpha", "gains"),
}


def fmt(values):
    """'[1, 0.5]': how a vector reads in tables and variant names."""
    return "[" + ", ".join(f"{v:g}" for v in values) + "]"


def param_text(value):
    """A parameter as a table cell: vectors as '[6, 4, 150, 25]', numbers with %g."""
    if isinstance(value, (list, tuple)):
        return fmt(value)
    return f"{value:g}" if isinstance(value, float) else str(value)


#: Characters of a variant name (a cell's gains aside): with ``3d_q3_`` before it and the
#: longest suffix after it (``_sweep_K_Ptau_K_Dtau_overshoot.png``) a file name is < 80.
MAX_VARIANT = 39


def _cut(name):
    """``name``, or if longer than :data:`MAX_VARIANT` its first 32 characters and 6 hex
    digits of a hash of the whole name (still one name per run)."""
    if len(name) <= MAX_VARIANT:
        return name
    return name[:32] + "_" + hashlib.sha1(name.encode()).hexdigest()[:6]


def slug(text):
    """A file-name-safe variant name: "setpoint_[1, 0.5]" -> "setpoint_1_0.5"."""
    out = "".join(c if c.isalnum() or c in ".-" else "_" for c in str(text))
    return "_".join(part for part in out.split("_") if part)


def _floats(name, values, n=None):
    values = tuple(finite_float(name, v) for v in values)
    if n is not None and len(values) != n:
        raise InvalidValue(name, f"{name} needs {n} values, got {len(values)}")
    return values


@dataclass(frozen=True)
class Run:
    """One simulation: the fields that describe it; ``None`` means the vehicle's default.

    Parameters
    ----------
    question : int
        Question of the script (2d.py: 2-5, quadrotor.py: 2-3).
    vehicle : {"2d", "3d"}
    controller : {"cascaded", "lqr"} (2D) or {"cascaded", "integral", "l1"} (3D)
    path : str
        The reference: 2D "setpoint", "figure8", "poly" (degree-8 rest-to-rest) or
        "naive" (``[t/T, 0]``); 3D "setpoint" (``[1, 1, 1]``) or "spiral".
    setpoint : tuple of float, m
        The 2D setpoint (``path="setpoint"``).
    gains : (K_P, K_D, K_Ptau, K_Dtau), optional
        Cascaded-control gains (1/s^2, 1/s, 1/s^2, 1/s).
    Q, R : tuple, optional
        Diagonals of the LQR weights (``controller="lqr"``).
    theta0 : float, rad, optional
        Initial 2D angle.
    yaw : {"zero", "ramp"}, optional
        3D desired yaw: 0, or ``(t/total_time) pi/3``.
    dropped : tuple of {"a", "v"}
        Figure-8 reference terms set to zero (A-4).
    feedforward : {"flat", "zero"}, optional
        A-5: differential-flatness ``omega_d, tau_d``, or none.
    K_I : float, 1/s^3, optional
        Integral gain (``controller="integral"``).
    A_s, lpf_alpha : float, optional
        L1 predictor pole (1/s, < 0) and low-pass coefficient (``controller="l1"``).
    disturbance : {"none", "constant", "time"}
        Disturbance acceleration added to the 3D vehicle.
    total_time : float, s, optional
        Horizon (default 2 pi in 2D, 3 pi in 3D).
    swept : tuple of str
        The gains a sweep varies (``K_P`` ... ``K_I``): shown by name in params and variant.
    name : str, optional
        Variant name given by the question catalogue (otherwise derived).
    """
    question: int
    vehicle: str
    controller: str = "cascaded"
    path: str = "setpoint"
    setpoint: tuple = None
    gains: tuple = None
    Q: tuple = None
    R: tuple = None
    theta0: float = None
    yaw: str = None
    dropped: tuple = ()
    feedforward: str = None
    K_I: float = None
    A_s: float = None
    lpf_alpha: float = None
    disturbance: str = "none"
    total_time: float = None
    swept: tuple = ()
    name: str = None

    def __post_init__(self):
        if self.vehicle not in VEHICLES:
            raise InvalidValue("vehicle", f"vehicle must be '2d' or '3d', got {self.vehicle!r}")
        for field, allowed in (("controller", CONTROLLERS[self.vehicle]),
                               ("path", PATHS[self.vehicle]),
                               ("disturbance", tuple(DISTURBANCES) if self.vehicle == "3d"
                                else ("none",))):
            if getattr(self, field) not in allowed:
                raise InvalidValue(field, f"{field} must be one of {', '.join(allowed)}, "
                                          f"got {getattr(self, field)!r}")
        set_ = object.__setattr__                     # frozen: normalise once, here
        if self.total_time is None:
            set_(self, "total_time", DEFAULT_TOTAL_TIME[self.vehicle])
        for field, n in (("setpoint", len(AXES[self.vehicle])), ("gains", 4), ("Q", 6),
                         ("R", 2)):
            if getattr(self, field) is not None:
                set_(self, field, _floats(field, getattr(self, field), n))
        if self.setpoint is not None and max(abs(x) for x in self.setpoint) > MAX_SETPOINT:
            raise InvalidValue("setpoint", f"setpoint must be within {MAX_SETPOINT:g} m of the "
                                           f"origin, got {fmt(self.setpoint)}")
        if self.theta0 is not None:
            set_(self, "theta0", in_interval("theta0", self.theta0, -math.pi / 2, math.pi / 2,
                                             low_open=True, high_open=True))
        for field, needs in (("Q", "lqr"), ("R", "lqr"), ("K_I", "integral"), ("A_s", "l1"),
                             ("lpf_alpha", "l1")):
            if getattr(self, field) is not None and self.controller != needs:
                raise InvalidValue(field, f"{field} applies to controller {needs}, "
                                          f"not {self.controller}")
        if self.gains is not None and self.controller == "lqr":
            raise InvalidValue("gains", "gains apply to controller cascaded, not lqr")

    # ------------------------------------------------------------ derived
    @cached_property
    def trajectory(self):
        """The reference: an object with ``update(t)`` and ``step_target``."""
        if self.vehicle == "3d":
            yaw_d = YawRamp(math.pi / 3, self.total_time) if self.yaw == "ramp" else 0.0
            return Setpoint(SETPOINT_3D, yaw_d) if self.path == "setpoint" else Spiral(yaw_d)
        if self.path == "setpoint":
            return Setpoint(self.setpoint or (1.0, 1.0))
        if self.path == "figure8":
            return WithoutTerms(Figure8(), self.dropped) if self.dropped else Figure8()
        base = (RestToRest if self.path == "poly" else NaiveLine)(self.total_time)
        return FlatFeedforward(base, Quadrotor_2D().g) if self.feedforward == "flat" else base

    @property
    def settings(self):
        """The vehicle attributes this run sets (name -> value), beyond the defaults."""
        s = dict(zip(GAIN_NAMES, self.gains)) if self.gains is not None else {}
        if self.controller == "lqr":
            s["Q_lqr"] = np.asarray(self.Q or LQR_Q, dtype=float)
            s["R_lqr"] = np.asarray(self.R or LQR_R, dtype=float)
        if self.theta0:
            s["theta"] = self.theta0
        if self.K_I is not None:
            s["K_I"] = self.K_I
        for name in ("A_s", "lpf_alpha"):
            if getattr(self, name) is not None:
                s[name] = getattr(self, name)
        return s

    @property
    def params(self):
        """What the table and the JSON show: the question's parameters, JSON-friendly."""
        default_T = math.isclose(self.total_time, DEFAULT_TOTAL_TIME[self.vehicle])
        shown = SHOWN.get((self.vehicle, self.question), ("controller",))
        out = {}
        for key in shown:
            value = self._param(key)
            if value is not None:
                out[key] = value
        if not default_T and "T" not in out:
            out["total_time"] = round(self.total_time, 4)
        for name in self.swept:
            out[name] = self.gain(name)
        return out

    def gain(self, name):
        """The value of gain ``name`` (``K_P`` ... ``K_Dtau``, ``K_I``) in this run, or None."""
        if name == "K_I":
            return self.K_I
        return None if self.gains is None else self.gains[GAIN_NAMES.index(name)]

    def with_gains(self, **gains):
        """This run with some gains replaced (a sweep cell); they are marked as swept."""
        values = dict(zip(GAIN_NAMES, self.gains or ()))
        values.update((k, float(v)) for k, v in gains.items() if k != "K_I")
        changes = {"swept": tuple(gains)}
        if values:
            changes["gains"] = tuple(values[k] for k in GAIN_NAMES)
        if "K_I" in gains:
            changes["K_I"] = float(gains["K_I"])
        return replace(self, **changes)

    def _param(self, key):
        if key in ("setpoint", "gains", "Q", "R"):
            value = getattr(self, key)
            if key in ("Q", "R") and self.controller == "lqr":
                value = value or (LQR_Q if key == "Q" else LQR_R)
            return None if value is None else [float(v) for v in value]
        if key == "theta0":
            return round(self.theta0 or 0.0, 4)
        if key == "reference":
            if self.path == "figure8":
                return ("full" if not self.dropped else
                        "without " + " and ".join(f"{x}_d" for x in self.dropped))
            return self.path
        if key == "T":
            return round(self.total_time, 4)
        if key == "task":
            return self.path
        if key == "yaw":
            return self.yaw or "zero"
        if key == "controller":
            return self.controller
        return getattr(self, key)

    @property
    def variant(self):
        """The run's name in tables, JSON and file names: its ``name`` (every run the
        question builders make has one: :func:`~aerial_mobility.course.experiments.variant_name`;
        else its parameters) and a non-default horizon (``_T3``), at most
        :data:`MAX_VARIANT` characters; then a sweep cell's gains (``_K_P_6``, JSON only)."""
        horizon = ("" if math.isclose(self.total_time, DEFAULT_TOTAL_TIME[self.vehicle])
                   or self.question == 5 else f"_T{self.total_time:.4g}")
        cell = "".join(f"_{k}_{self.gain(k):g}" for k in self.swept)
        name = self.name or "_".join(f"{k}_{param_text(v)}" for k, v in self.params.items()
                                     if k != "total_time" and k not in self.swept)
        return _cut(slug(name + horizon)) + ("_" + slug(cell) if cell else "")


def make_robot(run, seed=None, noise=True):
    """The vehicle of ``run`` with its settings applied (the vehicle checks each value).

    Raises :class:`~aerial_mobility.validation.InvalidValue` naming the attribute at fault.
    """
    robot = VEHICLES[run.vehicle](seed)
    if not noise:
        robot.sigma_t = robot.sigma_r = 0.0
    if run.controller in ("integral", "l1"):
        robot.adaptive = run.controller
    robot.total_time = run.total_time
    settings = run.settings
    if "Q_lqr" in settings:                 # both weights at once: one gain computation
        robot.set_lqr_weights(settings.pop("Q_lqr"), settings.pop("R_lqr"))
    for name, value in settings.items():
        setattr(robot, name, value)
    return robot


def null_metrics(axes):
    """The metrics of a run that diverged: every entry ``None``."""
    nothing = {name: None for name in axes}
    return {"rise_time": dict(nothing), "overshoot_pct": dict(nothing),
            "rmse": {**nothing, "combined": None}, "energy": None, "saturation": None,
            "peak_attitude": None}


# ------------------------------------------------------------ labels in words
# A run's label in the figures' keys and meshcat's key: what differs, in words (issue 27).
def _g_text(value):
    return f"{value:g}"


def _pi_text(value, unit="rad"):
    """'π/3' where the value is one, else '0.5 rad'."""
    for k in (1, 2, 3, 4, 6):
        if abs(abs(value) - math.pi / k) < 1e-3:
            return ("−" if value < 0 else "") + ("π" if k == 1 else f"π/{k}")
    return f"{value:g} {unit}"


def _horizon(T):
    for k in (1, 2, 3):
        if math.isclose(T, k * math.pi, rel_tol=1e-4):
            return f"T = {k if k > 1 else ''}π s"
    return f"T = {T:.3g} s"


#: The experiments of each question in a reader's words (the key of figures and meshcat).
LABELS = {
    ("2d", 2): {"setpoint_1_1_tuned": "setpoint [1, 1], tuned gains",
                "setpoint_1_0_tuned": "setpoint [1, 0], tuned gains",
                "setpoint_1_1_soft": "setpoint [1, 1], soft gains",
                "setpoint_1_0_soft": "setpoint [1, 0], soft gains"},
    ("2d", 3): {"lqr_setpoint_1_1": "LQR, setpoint [1, 1]",
                "lqr_setpoint_1_0": "LQR, setpoint [1, 0]",
                "lqr_R_x0.1": "LQR, R × 0.1", "lqr_R_x10": "LQR, R × 10",
                "lqr_Q_pos_vel_x10": "LQR, Q of p, v × 10",
                "lqr_Q_theta_omega_x10": r"LQR, Q of $\theta$, $\omega$ × 10",
                "lqr_theta0_pi_3": r"LQR from $\theta_0 = \pi/3$",
                "cascaded_theta0_pi_3": r"cascaded from $\theta_0 = \pi/3$"},
    ("2d", 4): {"figure8_full": "full reference", "figure8_without_a_d": "without $a_d$",
                "figure8_without_a_d_and_v_d": "without $a_d$ and $v_d$"},
    ("2d", 5): {"poly_flat_T6.28": "flatness feed-forward, T = 2π s",
                "naive_zero_T6.28": "naive reference, T = 2π s",
                "poly_zero_T6.28": r"no $\omega_d$, $\tau_d$ feed-forward, T = 2π s",
                "poly_flat_T2": "flatness feed-forward, T = 2 s",
                "naive_zero_T2": "naive reference, T = 2 s",
                "poly_zero_T2": r"no $\omega_d$, $\tau_d$ feed-forward, T = 2 s"},
    ("3d", 2): {"setpoint_yaw_zero": r"setpoint, $\psi_d = 0$", "setpoint_yaw_ramp": r"setpoint, $\psi_d$ ramp",
                "spiral_soft": "spiral, soft gains", "spiral_tuned": "spiral, tuned gains",
                "spiral_stiff": "spiral, stiff gains", "spiral_yaw_ramp": r"spiral, $\psi_d$ ramp"},
    ("3d", 3): {"setpoint_constant_ki_1": "setpoint, constant d, $K_I$ = 1",
                "setpoint_constant_ki_3": "setpoint, constant d, $K_I$ = 3",
                "setpoint_constant_ki_10": "setpoint, constant d, $K_I$ = 10",
                "spiral_constant_ki_1": "spiral, constant d, $K_I$ = 1",
                "spiral_constant_ki_3": "spiral, constant d, $K_I$ = 3",
                "spiral_constant_ki_10": "spiral, constant d, $K_I$ = 10",
                "setpoint_time_integral": "setpoint, varying d, integral",
                "setpoint_time_l1": "setpoint, varying d, L1",
                "spiral_time_integral": "spiral, varying d, integral",
                "spiral_time_l1": "spiral, varying d, L1"},
}


def run_label(run):
    """What differs in ``run``, in words: ``'setpoint [1, 0], soft gains'``,
    ``'spiral, varying d, L1'``. A run outside its question's experiments is described
    by its controller, reference and the parameters it sets."""
    known = LABELS.get((run.vehicle, run.question), {})
    horizon = "" if run.question == 5 else _default_horizon_suffix(run)
    base = run.name if run.name in known else None
    if base is not None:
        return known[base] + horizon
    words = [{"lqr": "LQR", "cascaded": "cascaded", "integral": "integral",
              "l1": "L1"}.get(run.controller, run.controller)]
    if run.path == "setpoint":
        words.append("setpoint " + ("[" + ", ".join(_g_text(v) for v in run.setpoint) + "]"
                                    if run.setpoint else ""))
    else:
        words.append({"figure8": "figure-8", "poly": "polynomial", "naive": "naive reference",
                      "spiral": "spiral"}[run.path])
    if run.gains is not None:
        words.append("gains " + ", ".join(_g_text(g) for g in run.gains))
    if run.theta0:
        words.append(f"θ₀ = {_pi_text(run.theta0)}")
    if run.dropped:
        words.append("without " + " and ".join(f"${x}_d$" for x in run.dropped))
    if run.yaw == "ramp":
        words.append(r"$\psi_d$ ramp")
    if run.disturbance != "none":
        words.append(f"{'constant' if run.disturbance == 'constant' else 'varying'} d")
    if run.K_I is not None:
        words.append(f"$K_I$ = {_g_text(run.K_I)}")
    if run.feedforward == "zero":
        words.append(r"no $\omega_d$, $\tau_d$")
    if run.question == 5:
        words.append(_horizon(run.total_time))
    return ", ".join(w.strip() for w in words) + horizon


def _default_horizon_suffix(run):
    if math.isclose(run.total_time, DEFAULT_TOTAL_TIME[run.vehicle]):
        return ""
    return f", {_horizon(run.total_time)}"
