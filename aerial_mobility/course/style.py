"""Runs in the scripts' process: the look shared by the figures and the meshcat scene.

One place for what a reader must find the same everywhere (issue 27): the column
width and the smallest font the figures are drawn for, a colour-blind-safe palette
(the run colours of the comparison figures are those of the meshcat key), the symbols
of every axis label (matplotlib mathtext) and each run's label in words. No matplotlib
import here: the meshcat scene uses it too.
"""
import math

COLUMN = 6.5            # in: the text column a figure is pasted into (drawn at this width)
MIN_POINTS = 7.0        # pt: no text smaller once the figure is scaled to the column
FONT = {"title": 8.5, "label": 8.0, "tick": 7.5, "legend": 7.5, "footer": 7.5}   # pt

# Okabe & Ito's colour-blind-safe palette (Color Universal Design): blue, vermillion,
# bluish green, orange, reddish purple, sky blue, grey, a darker yellow (legible on white);
# then Paul Tol's indigo and wine for questions of ten runs (B-3).
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#E69F00", "#CC79A7", "#56B4E9", "#555555",
           "#B8A000", "#332288", "#882255")
AXIS_COLORS = PALETTE[:3]                 # x, y, z
ROTOR_COLORS = PALETTE[:4]                # u1 ... u4 (also told apart by dashes)
ROTOR_DASHES = ("-", (0, (4, 1.5)), (0, (1.5, 1)), (0, (6, 1.5, 1.5, 1.5)))
MARK_COLOR = "#D55E00"                    # overshoot marks, divergence footer

#: The gains as mathtext symbols.
SYMBOLS = {"K_P": "$K_P$", "K_D": "$K_D$", "K_Ptau": r"$K_{P\tau}$", "K_Dtau": r"$K_{D\tau}$",
           "K_I": "$K_I$"}


def run_color(i):
    """The colour of the ``i``-th run of a question: its lines in the comparison figure
    and its vehicle, trail and key swatch in meshcat."""
    return PALETTE[i % len(PALETTE)]


def run_color_int(i):
    """:func:`run_color` as meshcat's integer ``0xRRGGBB``."""
    return int(run_color(i)[1:], 16)


# ------------------------------------------------------------------- run labels
def _g(value):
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
                "lqr_Q_theta_omega_x10": "LQR, Q of θ, ω × 10",
                "lqr_theta0_pi_3": "LQR from θ₀ = π/3",
                "cascaded_theta0_pi_3": "cascaded from θ₀ = π/3"},
    ("2d", 4): {"figure8_full": "full reference", "figure8_without_a_d": "without a_d",
                "figure8_without_a_d_and_v_d": "without a_d and v_d"},
    ("2d", 5): {"poly_flat_T6.28": "flatness feed-forward, T = 2π s",
                "naive_zero_T6.28": "naive reference, T = 2π s",
                "poly_zero_T6.28": "no ω_d, τ_d feed-forward, T = 2π s",
                "poly_flat_T2": "flatness feed-forward, T = 2 s",
                "naive_zero_T2": "naive reference, T = 2 s",
                "poly_zero_T2": "no ω_d, τ_d feed-forward, T = 2 s"},
    ("3d", 2): {"setpoint_yaw_zero": "setpoint, yaw 0", "setpoint_yaw_ramp": "setpoint, yaw ramp",
                "spiral_soft": "spiral, soft gains", "spiral_tuned": "spiral, tuned gains",
                "spiral_stiff": "spiral, stiff gains", "spiral_yaw_ramp": "spiral, yaw ramp"},
    ("3d", 3): {"setpoint_constant_ki_1": "setpoint, constant d, K_I = 1",
                "setpoint_constant_ki_3": "setpoint, constant d, K_I = 3",
                "setpoint_constant_ki_10": "setpoint, constant d, K_I = 10",
                "spiral_constant_ki_1": "spiral, constant d, K_I = 1",
                "spiral_constant_ki_3": "spiral, constant d, K_I = 3",
                "spiral_constant_ki_10": "spiral, constant d, K_I = 10",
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
        words.append("setpoint " + ("[" + ", ".join(_g(v) for v in run.setpoint) + "]"
                                    if run.setpoint else ""))
    else:
        words.append({"figure8": "figure-8", "poly": "polynomial", "naive": "naive reference",
                      "spiral": "spiral"}[run.path])
    if run.gains is not None:
        words.append("gains " + ", ".join(_g(g) for g in run.gains))
    if run.theta0:
        words.append(f"θ₀ = {_pi_text(run.theta0)}")
    if run.dropped:
        words.append("without " + " and ".join(f"{x}_d" for x in run.dropped))
    if run.yaw == "ramp":
        words.append("yaw ramp")
    if run.disturbance != "none":
        words.append(f"{'constant' if run.disturbance == 'constant' else 'varying'} d")
    if run.K_I is not None:
        words.append(f"K_I = {_g(run.K_I)}")
    if run.feedforward == "zero":
        words.append("no ω_d, τ_d")
    if run.question == 5:
        words.append(_horizon(run.total_time))
    return ", ".join(w.strip() for w in words) + horizon


def _default_horizon_suffix(run):
    from .runs import DEFAULT_TOTAL_TIME
    if math.isclose(run.total_time, DEFAULT_TOTAL_TIME[run.vehicle]):
        return ""
    return f", {_horizon(run.total_time)}"
