"""The command-line front end shared by ``2d.py`` and ``quadrotor.py``.

Flow: parse and validate (every mistake is one line on stderr and exit
status 2) -> build the question's runs -> simulate -> table, JSON, figures,
meshcat animation.

Exit status: 0 all runs finished; 1 a run could not be made (e.g. an
unimplemented stub in a student release) or a requested snapshot failed;
2 a command-line mistake; 3 at least one run diverged (its row says so, the
others still ran); 130 interrupted with Ctrl-C.
"""
import argparse
import json
import math
import os
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import experiments as ex
from .. import validation

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class OneLineParser(argparse.ArgumentParser):
    """argparse, but an error is one line on stderr (plus the --help hint) and exit 2."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


# ------------------------------------------------------------- value types
def _number(text):
    try:
        return validation.finite_float("value", text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}") from None


def _question_type(choices):
    def parse(text):
        try:
            q = int(text)
        except ValueError:
            q = None
        if q not in choices:
            allowed = ", ".join(str(c) for c in choices)
            raise argparse.ArgumentTypeError(f"must be one of {allowed}, got {text!r}")
        return q
    return parse


def _seed(text):
    try:
        s = int(text)
    except ValueError:
        s = -1
    if s < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return s


def _seed_count(text):
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= 10000:
        raise argparse.ArgumentTypeError(f"expected an integer in [1, 10000], got {text!r}")
    return n


@dataclass
class Option:
    """A command-line option: flags, argparse keywords, and the builder keyword it feeds."""
    dest: str
    flags: tuple
    kwargs: dict
    count: int = None            # exact number of values, checked with a clear message
    names: str = ""              # the values' names, for that message


def _options(vehicle):
    controllers = ("lqr", "cascaded") if vehicle == "2d" else ("cascaded", "integral", "l1")
    dim = 2 if vehicle == "2d" else 3
    gain_help = ("position/attitude gains K_P K_D K_Ptau K_Dtau (hint ranges 1-10 and "
                 "10-200; default %s)" % " ".join(f"{g:g}" for g in
                                                   (ex.GAINS_2D if dim == 2 else ex.GAINS_3D)["tuned"]))
    opts = [
        Option("setpoint", ("--setpoint",), dict(nargs="+", type=_number, metavar="X",
               help="setpoint position [x y] (m); default 1 1"), 2, "X Y"),
        Option("gains", ("--gains",), dict(nargs="+", type=_number, metavar="K",
               help=gain_help), 4, "KP KD KPtau KDtau"),
        Option("Q", ("--Q",), dict(nargs="+", type=_number, metavar="q",
               help="LQR state weights, diagonal of Q for [x y vx vy theta omega]; default "
                    + " ".join(f"{q:g}" for q in ex.LQR_Q)), 6, "6 diagonal values"),
        Option("R", ("--R",), dict(nargs="+", type=_number, metavar="r",
               help="LQR input weights, diagonal of R for [T/m-g, tau/J]; default "
                    + " ".join(f"{r:g}" for r in ex.LQR_R)), 2, "2 diagonal values"),
        Option("theta0", ("--theta0",), dict(type=_number, metavar="RAD",
               help="initial angle theta0 (rad, |theta0| < pi/2); the question compares pi/3")),
        Option("controller", ("--controller",), dict(choices=controllers,
               help="controller: " + ", ".join(controllers))),
        Option("no_ad", ("--no-ad",), dict(action="store_true", default=None,
               help="track the figure-8 without the acceleration feed-forward a_d")),
        Option("no_vd", ("--no-vd",), dict(action="store_true", default=None,
               help="track the figure-8 without the velocity reference v_d")),
        Option("total_time", ("--total-time",), dict(type=_number, metavar="S",
               help=f"horizon total_time (s), in (0, {validation.MAX_TOTAL_TIME:g}]; "
                    f"default {'2 pi' if dim == 2 else '3 pi'}")),
        Option("reference", ("--reference",), dict(choices=("poly", "naive"),
               help="poly: degree-8 rest-to-rest polynomial; naive: p = [t/T, 0]")),
        Option("feedforward", ("--feedforward",), dict(choices=("flat", "zero"),
               help="flat: differential-flatness omega_d, tau_d; zero: omega_d = tau_d = 0")),
        Option("task", ("--task",), dict(choices=("setpoint", "spiral"),
               help="setpoint [1, 1, 1] or the spiral [sin 2t, cos 2t - 1, 0.5 t]")),
        Option("yaw", ("--yaw",), dict(choices=("zero", "ramp"),
               help="desired yaw: zero, or the ramp (t/total_time) pi/3")),
        Option("ki", ("--ki",), dict(type=_number, metavar="K_I",
               help=f"integral gain K_I (default {ex.BEST_KI:g}, the best of "
                    + ", ".join(f"{k:g}" for k in ex.KI_VALUES) + ")")),
        Option("disturbance", ("--disturbance",), dict(choices=tuple(ex.DISTURBANCES),
               help="none; constant [0.5, 0.5, 1.0]; time [0.5, sin t, cos(sqrt(2) t)] (m/s^2)")),
        Option("A_s", ("--As",), dict(type=_number, metavar="A_S",
               help="L1 predictor pole a_s < 0 (A_s = a_s I; default -0.5)")),
        Option("lpf_alpha", ("--lpf-alpha",), dict(type=_number, metavar="ALPHA",
               help="L1 low-pass coefficient in [0, 1) (default 0.3)")),
    ]
    return opts


#: Question texts and the variant options each accepts.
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
            "(t/total_time) pi/3; the spiral with three gain sets",
            ("task", "yaw", "gains", "total_time")),
        3: ("B-3 adaptive control: constant disturbance [0.5, 0.5, 1.0] with integral control "
            "at three K_I (setpoint and spiral); time-variant disturbance [0.5, sin t, "
            "cos(sqrt(2) t)] with the best K_I and with L1 adaptive control",
            ("task", "controller", "disturbance", "ki", "A_s", "lpf_alpha", "gains",
             "total_time")),
    },
}

SCRIPT = {"2d": "2d.py", "3d": "quadrotor.py"}


def build_parser(vehicle):
    questions = QUESTIONS[vehicle]
    lines = [f"  {q}  {text}" for q, (text, _) in questions.items()]
    parser = OneLineParser(
        prog=SCRIPT[vehicle],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=("Run one question of the assignment. Without variant options a "
                     "question runs all of its experiments and prints one table.\n\n"
                     "questions:\n" + "\n".join(lines)),
        epilog=("Exit status: 0 all runs finished, 1 a run could not be made, 2 a "
                "command-line mistake, 3 a run diverged, 130 interrupted.\n"
                "Figures are saved under figures/."))
    parser.add_argument("question", type=_question_type(tuple(questions)),
                        help="question number (%s)" % ", ".join(str(q) for q in questions))
    variant = parser.add_argument_group("variant options (select one run of a question)")
    used = {dest for _, dests in questions.values() for dest in dests}
    for opt in _options(vehicle):
        if opt.dest in used:
            applies = [str(q) for q, (_, dests) in questions.items() if opt.dest in dests]
            kwargs = dict(opt.kwargs)
            kwargs["help"] = kwargs["help"] + f" [question {', '.join(applies)}]"
            kwargs.setdefault("default", None)
            variant.add_argument(*opt.flags, dest=opt.dest, **kwargs)
    shared = parser.add_argument_group("shared options")
    shared.add_argument("--seed", type=_seed, default=ex.DEFAULT_SEED,
                        help=f"noise seed (default {ex.DEFAULT_SEED}); the same seed prints "
                             "the same numbers")
    shared.add_argument("--no-noise", action="store_true",
                        help="switch the process noise off (sigma_t = sigma_r = 0)")
    shared.add_argument("--no-plot", action="store_true", help="do not draw or save figures")
    shared.add_argument("--show", action="store_true",
                        help="also open the figures in a window (only with a display)")
    shared.add_argument("--json", metavar="PATH",
                        help="write every run's question, variant, params and metrics as JSON")
    shared.add_argument("--no-vis", action="store_true", help="no meshcat animation")
    shared.add_argument("--no-wait", action="store_true",
                        help="send the animation and return at once (do not wait for Enter)")
    shared.add_argument("--html", metavar="PATH",
                        help="write the animation as one standalone, offline HTML file")
    shared.add_argument("--seeds", type=_seed_count, metavar="N",
                        help="run N seeds of every run as one batch and show each metric as "
                             "mean ± std (seeds --seed, ... drawn by the batch simulator)")
    gain_names = ", ".join(ex.GAIN_NAMES + (("K_I",) if vehicle == "3d" else ()))
    shared.add_argument("--sweep", nargs="+", metavar="NAME=START:STOP:COUNT",
                        help=f"sweep one or two gains ({gain_names}) over a grid, as one "
                             "batch with --seeds seeds per cell; saves a heat map under "
                             "figures/ and prints the best cell")
    shared.add_argument("--sweep-metric", choices=("rmse", "rise_time", "overshoot"),
                        help="what the sweep compares (default: rise_time for setpoints, "
                             "rmse for trajectories)")
    shared.add_argument("--snapshots", nargs="+", type=_number, metavar="T",
                        help="PNG screenshots of the animation at these simulated times (s), "
                             "saved under figures/ (needs Chromium)")
    return parser


# -------------------------------------------------------------- validation
def _writable(path, option):
    """Fail early (exit 2) if ``path`` cannot be written."""
    directory = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        return f"argument {option}: {path!r} is a directory"
    if not os.path.isdir(directory):
        return f"argument {option}: directory {directory!r} does not exist"
    existed = os.path.exists(path)
    try:
        with open(path, "a"):
            pass
    except OSError as exc:
        return f"argument {option}: cannot write {path!r} ({exc.strerror})"
    if not existed:
        os.remove(path)
    return None


def validate(parser, vehicle, args):
    """Check what argparse cannot; every failure is ``parser.error`` (exit 2)."""
    questions = QUESTIONS[vehicle]
    flag_of = {opt.dest: opt.flags[0] for opt in _options(vehicle)}
    allowed = questions[args.question][1]
    for opt in _options(vehicle):
        value = getattr(args, opt.dest, None)
        if value is None:
            continue
        if opt.dest not in allowed:
            owners = [str(q) for q, (_, d) in questions.items() if opt.dest in d]
            parser.error(f"argument {opt.flags[0]} belongs to question {' and '.join(owners)} "
                         f"of {SCRIPT[vehicle]}, not question {args.question}")
        if opt.count is not None and len(value) != opt.count:
            parser.error(f"argument {opt.flags[0]}: expected {opt.count} values "
                         f"({opt.names}), got {len(value)}")
    try:
        if args_get(args, "gains") is not None:
            for name, g in zip(ex.GAIN_NAMES, args.gains):
                validation.gain(f"{name} in --gains", g)
        if args_get(args, "total_time") is not None:
            validation.total_time(args.total_time, "--total-time")
        if args_get(args, "theta0") is not None:
            validation.in_interval("--theta0", args.theta0, -math.pi / 2, math.pi / 2,
                                   low_open=True, high_open=True)
        if args_get(args, "ki") is not None:
            validation.gain("--ki", args.ki)
        if args_get(args, "A_s") is not None and args.A_s >= 0:
            raise ValueError(f"--As must be negative (a stable predictor), got {args.A_s:g}")
        if args_get(args, "lpf_alpha") is not None:
            validation.in_interval("--lpf-alpha", args.lpf_alpha, 0, 1, high_open=True)
        if args_get(args, "Q") is not None or args_get(args, "R") is not None:
            _check_lqr(args)
    except ValueError as exc:
        parser.error(str(exc))
    _check_combinations(parser, vehicle, args, flag_of)
    if args.snapshots:
        if args.no_vis:
            parser.error("argument --snapshots: needs the animation, drop --no-vis")
        horizon = args_get(args, "total_time") or (2 * math.pi if vehicle == "2d" else 3 * math.pi)
        for t in args.snapshots:
            if not 0 <= t <= horizon:
                parser.error(f"argument --snapshots: times must be in [0, {horizon:.4g}] s "
                             f"(the horizon), got {t:g}")
    if args.sweep:
        _check_sweep(parser, vehicle, args)
    if args.html and args.no_vis:
        parser.error("argument --html: needs the animation, drop --no-vis")
    for option, path in (("--json", args.json), ("--html", args.html)):
        if path:
            problem = _writable(path, option)
            if problem:
                parser.error(problem)
    if args.question == 1:
        for name in ("json", "html", "snapshots"):
            if getattr(args, name):
                parser.error(f"argument --{name}: question 1 prints the model only "
                             "(no runs to save)")


def _check_sweep(parser, vehicle, args):
    from . import sweep
    if args.question == 1:
        parser.error("argument --sweep: question 1 prints the model only")
    if len(args.sweep) > 2:
        parser.error(f"argument --sweep: one or two gains, got {len(args.sweep)}")
    allowed = ex.GAIN_NAMES + (("K_I",) if vehicle == "3d" else ())
    try:
        args.sweep_axes = [sweep.parse_axis(text, allowed) for text in args.sweep]
    except ValueError as exc:
        parser.error(f"argument --sweep: {exc}")
    names = [a.name for a in args.sweep_axes]
    if len(set(names)) != len(names):
        parser.error("argument --sweep: the two gains must differ")
    if vehicle == "2d" and args.question == 3 and (args_get(args, "controller") or "lqr") == "lqr":
        parser.error("argument --sweep: gains apply to --controller cascaded, not lqr")
    if "K_I" in names and (args.question != 3 or (args_get(args, "controller") or "integral")
                           != "integral"):
        parser.error("argument --sweep: K_I applies to question 3 with --controller integral")
    cells = int(np.prod([len(a.values) for a in args.sweep_axes])) * (args.seeds or 1)
    if cells > sweep.MAX_COPIES:
        parser.error(f"argument --sweep: {cells} copies (cells x seeds) is more than "
                     f"{sweep.MAX_COPIES}")


def args_get(args, name):
    return getattr(args, name, None)


def _check_lqr(args):
    from ..quadrotor_2d import Quadrotor_2D
    for name, value in (("Q", args.Q), ("R", args.R)):
        for v in value or ():
            if v < 0 or (name == "R" and v == 0):
                kind = "positive" if name == "R" else "non-negative"
                raise ValueError(f"--{name} values must be {kind} (LQR needs Q positive "
                                 f"semidefinite, R positive definite), got {v:g}")
    robot = Quadrotor_2D()
    try:          # the setters compute the gain and refuse weights without a stabilising one
        robot.Q_lqr = robot.Q_lqr if args.Q is None else args.Q
        robot.R_lqr = robot.R_lqr if args.R is None else args.R
    except ValueError as exc:
        raise ValueError(f"--Q/--R: {exc}") from None


def _check_combinations(parser, vehicle, args, flag_of):
    """Options that only make sense with a certain controller."""
    controller = args_get(args, "controller")
    if vehicle == "2d" and args.question == 3:
        controller = controller or "lqr"
        if controller == "cascaded":
            for dest in ("Q", "R"):
                if args_get(args, dest) is not None:
                    parser.error(f"argument {flag_of[dest]}: applies to --controller lqr")
        elif args_get(args, "gains") is not None:
            parser.error("argument --gains: applies to --controller cascaded")
    if vehicle == "3d" and args.question == 3:
        controller = controller or "integral"
        if args_get(args, "ki") is not None and controller != "integral":
            parser.error("argument --ki: applies to --controller integral")
        for dest in ("A_s", "lpf_alpha"):
            if args_get(args, dest) is not None and controller != "l1":
                parser.error(f"argument {flag_of[dest]}: applies to --controller l1")


# ------------------------------------------------------------------ runs
def build_runs(vehicle, args):
    """All runs of the question, or the single run the variant options describe."""
    q = args.question
    allowed = QUESTIONS[vehicle][q][1]
    chosen = {dest: getattr(args, dest) for dest in allowed if getattr(args, dest) is not None}
    if not chosen and not args.sweep:
        return ex.all_runs_2d(q) if vehicle == "2d" else ex.all_runs_3d(q)
    for dest in ("setpoint", "gains", "Q", "R"):
        if dest in chosen:
            chosen[dest] = tuple(chosen[dest])
    builders = {("2d", 2): ex.q2_2d, ("2d", 3): ex.q3_2d, ("2d", 4): ex.q4_2d,
                ("2d", 5): ex.q5_2d, ("3d", 2): ex.q2_3d, ("3d", 3): ex.q3_3d}
    return [builders[vehicle, q](**chosen)]


# ---------------------------------------------------------------- output
def model_printout(vehicle, out=None):
    """Question 1: the state after steps 0, 10 and 20 of a constant input, noise off."""
    from .. import Quadrotor, Quadrotor_2D
    out = out or sys.stdout
    if vehicle == "2d":
        robot = Quadrotor_2D()
        u = np.array([0.019, 0.023]) * 9.81
        fields = (("pos", "p"), ("vel", "v"), ("theta", "theta"), ("omega", "omega"))
    else:
        robot = Quadrotor()
        u = np.array([0.006, 0.008, 0.010, 0.012]) * 9.81
        fields = (("pos", "p"), ("vel", "v"), ("quaternion", "q"), ("omega", "omega"))
    robot.sigma_t = robot.sigma_r = 0.0
    blocks = []
    for i in range(21):
        robot.dynamics(u)
        if i % 10 == 0:
            blocks.append("\n".join(f"{label}: {getattr(robot, name)}" for label, name in fields))
    print(("\n" + "*" * 40 + "\n").join(blocks), file=out)


def main(vehicle, argv=None):
    """Entry point of both scripts; returns the exit status."""
    parser = build_parser(vehicle)
    args = parser.parse_args(argv)
    validate(parser, vehicle, args)
    try:
        return _run(vehicle, args)
    except NotImplementedError as exc:     # a stub of the student release
        print(f"{SCRIPT[vehicle]}: {stub_message(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:              # Ctrl-C during a run: the server is already stopped
        print(f"{SCRIPT[vehicle]}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def stub_message(exc):
    """'Problem A-2: complete Quadrotor_2D.cascaded_control (aerial_mobility/...py:153)'."""
    frame = traceback.extract_tb(exc.__traceback__)[-1]
    path = Path(frame.filename).resolve()
    root = Path(__file__).resolve().parents[2]
    where = path.relative_to(root) if path.is_relative_to(root) else path
    return f"{exc} ({where}:{frame.lineno})"


def _run(vehicle, args):
    if args.question == 1:
        model_printout(vehicle)
        return EXIT_OK
    from . import plotting
    from .tables import table, text_table
    if not args.no_plot:
        plotting.use_backend(args.show)
    noise = not args.no_noise
    runs = build_runs(vehicle, args)
    if args.sweep:
        return _sweep(vehicle, args, runs[0], noise)
    # the single runs (seed --seed) feed the figures and the animation; with --seeds the
    # table comes from the batch, so they are made only when something draws them
    needed = not args.seeds or not args.no_plot or not args.no_vis
    results = [ex.execute(run, seed=args.seed, noise=noise) for run in runs] if needed else []
    summaries = ([ex.execute_seeds(run, args.seeds, args.seed, noise) for run in runs]
                 if args.seeds else [ex.summarize(r) for r in results])
    for s in summaries:
        if s.diverged or s.n_diverged:
            detail = s.diverged if s.n_seeds == 1 else f"{s.n_diverged} of {s.n_seeds} seeds diverged"
            print(f"{SCRIPT[vehicle]}: run {s.run.variant}: {detail}", file=sys.stderr)
    title = QUESTIONS[vehicle][args.question][0]
    how = ("noise off" if not noise else
           f"noise on, {args.seeds} seeds from {args.seed}, mean ± std" if args.seeds else
           f"noise on, seed {args.seed}")
    print(f"{SCRIPT[vehicle]} question {args.question}: {title} ({how})\n")
    print(text_table(*table(summaries, vehicle)))
    if args.json:
        with open(args.json, "w") as f:
            json.dump([s.as_json() for s in summaries], f, indent=2)
        print(f"\nJSON written to {args.json}")
    if not args.no_plot:
        paths = [plotting.plot_run(r) for r in results]
        print(f"\nfigures: {', '.join(str(p) for p in paths)}")
        if args.show and plotting.display_available():
            plotting.show()
    vis_ok = True
    if not args.no_vis:
        from . import visualize
        vis_ok = visualize.present(results, args, out=sys.stdout, err=sys.stderr)
    if any(s.diverged or s.n_diverged for s in summaries):
        return EXIT_DIVERGED
    return EXIT_OK if vis_ok else EXIT_FAILED


def _sweep(vehicle, args, run, noise):
    """--sweep: the grid as one batch, a heat map, the best cell."""
    from . import plotting, sweep
    metric = args.sweep_metric or ("rmse" if run.trajectory.step_target is None
                                   or run.question == 5 else "rise_time")
    n_seeds = args.seeds or 1
    if not noise:
        print("note: --no-noise with a sweep: every seed gives the same numbers", file=sys.stderr)
    result = sweep.run_sweep(run, args.sweep_axes, n_seeds, args.seed, metric)
    print(f"{SCRIPT[vehicle]} question {args.question}, {run.variant}: sweep of "
          + " x ".join(f"{a.name} ({len(a.values)} values)" for a in result.axes)
          + f", {n_seeds} seeds per cell, {metric}")
    unit = {"rmse": "m", "rise_time": "s", "overshoot": "%"}[metric]
    print(sweep.describe_best(result, unit))
    if result.diverged.any():
        print(f"{SCRIPT[vehicle]}: {int(result.diverged.sum())} of {result.diverged.size * n_seeds} "
              f"copies diverged ({int((result.diverged == n_seeds).sum())} cells entirely)",
              file=sys.stderr)
    if not args.no_plot:
        print(f"heat map: {plotting.plot_sweep(result, run)}")
    if args.json:                 # one entry per cell, like the runs of a question
        with open(args.json, "w") as f:
            json.dump([s.as_json() for s in result.summaries], f, indent=2)
        print(f"JSON written to {args.json}")
    return EXIT_DIVERGED if result.diverged.any() else EXIT_OK
