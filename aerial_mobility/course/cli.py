"""The command line shared by ``2d.py`` and ``quadrotor.py``: parse, translate, call a job.

The options become runs (:func:`experiments.question_runs`); the runs and the
vehicles check their own values, and a refused value is reported under the
option that carried it (one line on stderr, exit status 2). Then one job of
:mod:`~aerial_mobility.course.jobs` runs: the printout, the runs, the seeds or a sweep.
"""
import argparse
import gc
import sys
import textwrap

from . import experiments as ex
from . import files, jobs, runs, sweep
from .jobs import EXIT_DIVERGED, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE  # noqa: F401
from .jobs import OneLineParser
from .tables import terminal_width
from ..validation import InvalidValue, number

#: The option that carries each value the model may refuse.
FLAG_OF = {"K_P": "--gains", "K_D": "--gains", "K_Ptau": "--gains", "K_Dtau": "--gains",
           "gains": "--gains", "setpoint": "--setpoint", "Q": "--Q", "R": "--R",
           "Q_lqr": "--Q", "R_lqr": "--R", "Q_lqr/R_lqr": "--Q/--R", "theta0": "--theta0",
           "theta": "--theta0", "K_I": "--ki", "A_s": "--As", "lpf_alpha": "--lpf-alpha",
           "total_time": "--total-time", "controller": "--controller"}


def _number(text):
    try:
        return number(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite number (or e.g. pi/3), got {text!r}")


def _integer(low, high):
    def parse(text):
        if not text.strip().isdigit() or not low <= int(text) <= high:
            raise argparse.ArgumentTypeError(f"expected an integer in [{low}, {high}], got {text!r}")
        return int(text)
    return parse


def flag(dest):
    return "--" + {"no_ad": "no-ad", "no_vd": "no-vd", "total_time": "total-time",
                   "A_s": "As", "lpf_alpha": "lpf-alpha"}.get(dest, dest)


def _dpi(text):
    value = _number(text)
    if not 20 <= value <= 1200:
        raise argparse.ArgumentTypeError(f"expected dots per inch in [20, 1200], got {text!r}")
    return value


def _scale(text):
    value = _number(text)
    if not 0.5 <= value <= 4:
        raise argparse.ArgumentTypeError(f"expected a factor in [0.5, 4], got {text!r}")
    return value


class _Help(argparse.RawDescriptionHelpFormatter):
    """argparse's help at the terminal's width (at most 120 columns)."""
    def __init__(self, prog):
        super().__init__(prog, width=terminal_width(), max_help_position=32)


def _paragraphs(*texts, indent=""):
    """Each text wrapped to the terminal's width (argparse keeps a raw description)."""
    width = terminal_width() - 2
    return "\n".join(textwrap.fill(t, width, initial_indent=indent,
                                   subsequent_indent=indent + ("    " if indent else "")) for t in texts)


def build_parser(vehicle):
    questions = ex.QUESTIONS[vehicle]
    parser = OneLineParser(
        prog=ex.SCRIPT[vehicle], formatter_class=_Help,
        description=(_paragraphs("Run one question of the assignment. Without variant options "
                                 "a question runs all of its experiments and prints one table.")
                     + "\n\nquestions:\n"
                     + _paragraphs(*(f"{q}  {text}" for q, (text, _) in questions.items()),
                                   indent="  ")),
        epilog=_paragraphs("Exit status: 0 all runs finished, 1 a run could not be made, 2 a "
                           "command-line mistake, 3 a run diverged, 130 interrupted.",
                           "Figures are saved under figures/: one per run and one comparison "
                           "per question (<2d|3d>_q<N>_compare)."))
    parser.add_argument("question", type=_integer(min(questions), max(questions)),
                        help="question number (%s)" % ", ".join(map(str, questions)))
    variant = parser.add_argument_group("variant options (select one run of a question)")
    for dest, opt in ex.variant_options(vehicle).items():
        owners = [str(q) for q, (_, dests) in questions.items() if dest in dests]
        kwargs = (dict(action="store_true") if opt.count == 0 else
                  dict(choices=opt.choices) if opt.choices else
                  dict(nargs="+" if opt.count > 1 else None, type=_number, metavar=opt.metavar))
        if owners:
            variant.add_argument(flag(dest), dest=dest, default=None, **kwargs,
                                 help=opt.help + f" [question {', '.join(owners)}]")
    shared = parser.add_argument_group("shared options")
    add = shared.add_argument
    add("--seed", type=_integer(0, 2**63), default=ex.DEFAULT_SEED,
        help=f"noise seed (default {ex.DEFAULT_SEED}); the same seed prints the same numbers")
    add("--no-noise", action="store_true", help="process noise off (sigma_t = sigma_r = 0)")
    add("--no-plot", action="store_true", help="do not draw or save figures")
    add("--show", action="store_true", help="also open the figures in a window (with a display)")
    add("--format", nargs="+", choices=("png", "pdf", "svg"), default=None, dest="formats",
        metavar="EXT", help="figure formats, several allowed: png, pdf, svg (default png); "
        "figures are drawn for a 6.5 in column")
    add("--dpi", type=_dpi, default=None, help="PNG resolution in dots per inch (default 150)")
    add("--json", metavar="PATH", help="write every run's question, variant, params and metrics")
    add("--no-vis", action="store_true", help="no meshcat animation")
    add("--no-wait", action="store_true", help="send the animation and return at once")
    add("--html", metavar="PATH", help="write the animation as one standalone, offline HTML file")
    add("--seeds", type=_integer(1, 10000), metavar="N",
        help="run N seeds of every run as one batch; each metric as mean ± std")
    add("--sweep", nargs="+", metavar="NAME=START:STOP:COUNT", help="sweep one or two gains ("
        + ", ".join(ex.GAIN_NAMES + (("K_I",) if vehicle == "3d" else ())) + ") on a grid, "
        "--seeds seeds per cell, as one batch; heat map under figures/, best cell printed")
    add("--sweep-metric", choices=("rmse", "rise_time", "overshoot"),
        help="what the sweep compares (default: rise_time for setpoints, rmse for trajectories)")
    add("--snapshots", nargs="+", type=_number, metavar="T",
        help="PNG screenshots of the animation at these simulated times (s), under figures/")
    add("--snapshot-scale", type=_scale, default=2.0, metavar="K",
        help="snapshot resolution: K x 960 x 720 px, lines and text scaled alike (default 2)")
    return parser


def translate(parser, vehicle, args):
    """The runs the options describe; every mistake is ``parser.error`` (exit 2)."""
    allowed = ex.QUESTIONS[vehicle][args.question][1]
    options = {}
    for dest, opt in ex.variant_options(vehicle).items():
        value = getattr(args, dest, None)
        if value is None:
            continue
        if dest not in allowed:
            owners = [str(q) for q, (_, d) in ex.QUESTIONS[vehicle].items() if dest in d]
            parser.error(f"argument {flag(dest)} belongs to question {' and '.join(owners)} of "
                         f"{ex.SCRIPT[vehicle]}, not question {args.question}")
        if opt.count > 1 and len(value) != opt.count:
            parser.error(f"argument {flag(dest)}: expected {opt.count} values ({opt.names}), "
                         f"got {len(value)}")
        options[dest] = tuple(value) if isinstance(value, list) else value
    rules = [(args.question == 1 and (args.json or args.html or args.snapshots or args.seeds
              or args.sweep), "--json/--html/--snapshots/--seeds/--sweep",
              "question 1 prints the model only (no runs)"),
             ((args.html or args.snapshots) and args.no_vis, "--html/--snapshots",
              "needs the animation, drop --no-vis"),
             (args.sweep and (args.html or args.snapshots), "--sweep",
              "draws a heat map, not an animation: drop --html/--snapshots"),
             (args.sweep_metric and not args.sweep, "--sweep-metric", "needs --sweep")]
    for broken, option, why in rules:
        if broken:
            parser.error(f"argument {option}: {why}")
    try:
        todo = (ex.question_runs(vehicle, args.question, options, single=bool(args.sweep))
                if args.question > 1 else [])
        for run in todo:
            runs.make_robot(run)                # the vehicle checks the values it owns
    except InvalidValue as exc:
        parser.error(f"argument {FLAG_OF.get(exc.name, exc.name)}: {exc}")
    for t in args.snapshots or ():
        horizon = max(run.total_time for run in todo)
        if not 0 <= t <= horizon:
            parser.error(f"argument --snapshots: times must be in [0, {horizon:.4g}] s (the "
                         f"horizon), got {t:g}")
    try:
        jobs.check_memory(todo, args.seeds or 1)    # before anything is built
    except ValueError as exc:
        parser.error(str(exc))
    for option, path in (("--json", args.json), ("--html", args.html)):
        try:
            path is None or files.check_writable(path)
        except ValueError as exc:
            parser.error(f"argument {option}: cannot write there: {exc}")
    if args.question > 1:
        try:                                    # before matplotlib reads MPLBACKEND (it is
            files.check_backend()               # then imported without it: no traceback)
        except ValueError as exc:
            if not args.no_plot:                # with --no-plot no backend is ever used
                parser.error(f"{exc}; or add --no-plot")
    if not args.no_plot and args.question > 1:
        from .plotting import FIGURE_DIR
        try:
            files.check_directory(FIGURE_DIR)
        except ValueError as exc:
            parser.error(f"the figures cannot be saved under {FIGURE_DIR}/ ({exc}); use --no-plot")
    if args.sweep:
        try:
            args.sweep_axes, args.sweep_metric = sweep.check_sweep(
                todo[0], args.sweep, args.seeds or 1, args.sweep_metric)
        except ValueError as exc:
            parser.error(f"argument --sweep: {exc}")
    return todo


def run(vehicle):
    """What ``2d.py`` and ``quadrotor.py`` run: :func:`main` on the command line, then
    ``gc.freeze()``: the process ends right after, and its last garbage collections would
    otherwise walk every object the figures made (0.1-0.3 s of a job's wall time)."""
    status = main(vehicle)
    gc.freeze()
    return status


def main(vehicle, argv=None):
    """Entry point of both scripts; returns the exit status."""
    parser = build_parser(vehicle)
    args = parser.parse_args(argv)
    todo = translate(parser, vehicle, args)
    outputs = jobs.Outputs(json=args.json, plot=not args.no_plot, show=args.show,
                           vis=not args.no_vis, html=args.html,
                           snapshots=tuple(args.snapshots or ()), wait=not args.no_wait,
                           formats=tuple(dict.fromkeys(args.formats or ("png",))),
                           dpi=args.dpi, scale=args.snapshot_scale)
    noise, script = not args.no_noise, ex.SCRIPT[vehicle]
    if outputs.plot:
        from . import plotting
        plotting.use_backend(args.show)
    try:
        if args.question == 1:
            status = jobs.printout(vehicle)
        elif args.sweep:
            status = jobs.run_sweep(vehicle, args.question, todo[0], args.sweep_axes,
                                    args.seeds or 1, args.seed, noise, args.sweep_metric,
                                    outputs)
        elif args.seeds:
            status = jobs.run_seeds(vehicle, args.question, todo, args.seeds, args.seed, noise,
                                    outputs)
        else:
            status = jobs.run_question(vehicle, args.question, todo, args.seed, noise, outputs)
        sys.stdout.flush()                      # a closed or full stdout fails here, not at exit
        return status
    except NotImplementedError as exc:          # a stub of the student release
        print(f"{script}: {jobs.stub_message(exc)}", file=sys.stderr)
    except KeyboardInterrupt:                   # Ctrl-C during a run: the viewer is stopped
        print(f"{script}: interrupted", file=sys.stderr)
        return jobs.EXIT_INTERRUPTED
    except BrokenPipeError:                     # e.g. `python 2d.py 2 | head -1`
        sys.stdout = None                       # nothing more to write (and no flush error)
    except OSError as exc:                      # a full disk, stdout on /dev/full, ...
        print(f"{script}: cannot write {exc.filename or 'to standard output'}: "
              f"{exc.strerror or exc}", file=sys.stderr)
    return jobs.EXIT_FAILED
