"""The scripts' jobs: question 1's printout, a question's runs, the runs over seeds, a sweep.

Each job takes plain arguments (runs, seeds, an :class:`Outputs`) and returns
the exit status; the command line (:mod:`aerial_mobility.course.cli`) only
parses the options and calls one of them, and the report uses the same
functions below (:func:`~aerial_mobility.course.experiments.execute` ...).

Exit status: 0 all runs finished; 1 a run could not be made or a requested
output failed; 2 a command-line mistake; 3 at least one run diverged (its row
says so, the others still ran); 130 interrupted with Ctrl-C.
"""
import argparse
import contextlib
import json
import math
import re
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

from . import experiments as ex
from . import files
from .files import atomic_write
from .tables import UNITS, file_list, table, terminal_table, wrap

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class OneLineParser(argparse.ArgumentParser):
    """argparse, but an error is one line on stderr (plus the --help hint) and exit 2;
    ``-1e-3`` is a number, not an option."""
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|pi)")

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


@dataclass
class Outputs:
    """What a job writes besides the table: JSON, figures, the meshcat viewer."""
    json: str = None              # path of the JSON file, or None
    plot: bool = True             # save the figures under figures/
    show: bool = False            # also open them in a window (only with a display)
    vis: bool = True              # animate in meshcat
    html: str = None              # path of the offline HTML export, or None
    snapshots: tuple = ()         # simulated times (s) of PNG screenshots
    wait: bool = True             # keep the viewer up until Enter
    formats: tuple = ("png",)     # figure formats: png, pdf, svg (the same figure in each)
    dpi: float = None             # PNG resolution (dots per inch; None: plotting.DPI)
    scale: float = 1.0            # snapshot resolution: x 960 x 720 px


#: Memory estimates: a single run's log per step (state, forces, reference, figures),
#: and one copy of a batch (metrics are accumulated as it runs: no per-step log).
LOG_BYTES_PER_STEP, BATCH_BYTES_PER_COPY = 2048, 8192


def check_memory(runs, n_seeds):
    """``ValueError`` naming the size if ``runs`` (each over ``n_seeds`` seeds) would need
    more memory than the machine has; checked before anything is built."""
    steps = max((run.total_time for run in runs), default=0.0) / 0.01 + 1
    needed = len(runs) * (steps * LOG_BYTES_PER_STEP + n_seeds * BATCH_BYTES_PER_COPY)
    files.check_memory(needed, "this run")


def strict(value):
    """``value`` with every non-finite float replaced by None (JSON has no inf or NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict(v) for v in value]
    return value


def write_json(path, summaries):
    """Every summary's JSON entry, strict JSON, written atomically."""
    text = json.dumps(strict([s.as_json() for s in summaries]), indent=2, allow_nan=False)
    atomic_write(path, text + "\n")


def printout(vehicle, out=None):
    """Question 1: the model's state after steps 0, 10, 20 of a constant input."""
    ex.model_printout(vehicle, out or sys.stdout)
    return EXIT_OK


def _figures(runs, outputs):
    """The :class:`~aerial_mobility.course.plotting.Drawer` of a job's figures (None with
    --no-plot): they are drawn while the next run simulates, or after the table."""
    if not outputs.plot:
        return contextlib.nullcontext()
    from . import plotting
    return plotting.Drawer(runs, show=outputs.show, output=figure_output(outputs))


def figure_output(outputs):
    """The :class:`~aerial_mobility.course.plotting.Output` of ``outputs`` (formats, dpi)."""
    from . import plotting
    return plotting.Output(tuple(outputs.formats), outputs.dpi or plotting.DPI)



def _simulate(runs, seed, noise, drawer):
    """Each run with ``seed``, its figure handed to ``drawer`` as soon as it is done."""
    results = []
    for run in runs:
        results.append(ex.execute(run, seed=seed, noise=noise))
        if drawer is not None:
            drawer.submit(results[-1])
    return results


def run_question(vehicle, question, runs, seed, noise, outputs, out=None, err=None):
    """Simulate ``runs`` with ``seed``; print the table; write what ``outputs`` asks."""
    with _figures(runs, outputs) as drawer:
        results = _simulate(runs, seed, noise, drawer)
        how = f"noise on, seed {seed}" if noise else "noise off"
        return _finish(vehicle, question, [ex.summarize(r) for r in results], results, how,
                       outputs, out or sys.stdout, err or sys.stderr, drawer)


def run_seeds(vehicle, question, runs, n_seeds, seed, noise, outputs, out=None, err=None):
    """Each run over ``n_seeds`` seeds as one batch: the table shows mean ± std.

    The figures and the viewer show the single runs with ``seed``, simulated only
    when something draws them (first: their figures are drawn while the batches run).
    """
    with _figures(runs, outputs) as drawer:
        results = _simulate(runs, seed, noise, drawer) if outputs.plot or outputs.vis else []
        summaries = [ex.execute_seeds(run, n_seeds, seed, noise) for run in runs]
        how = f"noise on, {n_seeds} seeds from {seed}, mean ± std" if noise else "noise off"
        return _finish(vehicle, question, summaries, results, how, outputs,
                       out or sys.stdout, err or sys.stderr, drawer)


def _finish(vehicle, question, summaries, results, how, outputs, out, err, drawer=None):
    """The table first (flushed: it is on the screen before any figure is waited for),
    then the JSON, the figures and the viewer."""
    script = ex.SCRIPT[vehicle]
    for s in summaries:
        if s.diverged or s.n_diverged:
            detail = s.diverged if s.n_seeds == 1 else f"{s.n_diverged} of {s.n_seeds} seeds diverged"
            print(wrap(f"{script}: run {s.run.variant}: {detail}"), file=err)
    title = ex.QUESTIONS[vehicle][question][0]
    print(wrap(f"{script} question {question}: {title} ({how})", indent=""), file=out)
    print(wrap(UNITS) + "\n", file=out)
    print(terminal_table(*table(summaries, vehicle)), file=out, flush=True)
    if outputs.json:
        write_json(outputs.json, summaries)
        print(f"\nJSON written to {outputs.json}", file=out, flush=True)
    if drawer is not None:
        from . import plotting
        paths = drawer.paths()
        print("\n" + file_list("figures", [p.with_suffix("." + ext) for p in paths
                                            for ext in drawer.output.formats]),
              file=out, flush=True)
        if outputs.show and plotting.display_available():
            plotting.show()
    shown = True
    if outputs.vis:
        from . import visualize
        shown = visualize.present(results, html=outputs.html, snapshots=outputs.snapshots,
                                  wait=outputs.wait, out=out, err=err, scale=outputs.scale)
    if any(s.diverged or s.n_diverged for s in summaries):
        return EXIT_DIVERGED
    return EXIT_OK if shown else EXIT_FAILED


def run_sweep(vehicle, question, run, axes, n_seeds, seed, noise, metric, outputs, out=None,
              err=None):
    """A grid of one or two gains over ``n_seeds`` seeds per cell, as one batch."""
    from . import sweep
    out, err = out or sys.stdout, err or sys.stderr
    script = ex.SCRIPT[vehicle]
    if not noise:
        print("note: --no-noise with a sweep: every seed gives the same numbers", file=err)
    result = sweep.run_sweep(run, axes, n_seeds, seed, metric)
    print(f"{script} question {question}, {run.variant}: sweep of "
          + " x ".join(f"{a.name} ({len(a.values)} values)" for a in result.axes)
          + f", {n_seeds} seeds per cell, {metric}", file=out)
    unit = {"rmse": "m", "rise_time": "s", "overshoot": "%"}[metric]
    print(sweep.describe_best(result, unit), file=out)
    if result.diverged.any():
        print(f"{script}: {int(result.diverged.sum())} of {result.diverged.size * n_seeds} "
              f"copies diverged ({int((result.diverged == n_seeds).sum())} cells entirely)",
              file=err)
    if outputs.plot:
        from . import plotting
        path = plotting.plot_sweep(result, run, show=outputs.show, output=figure_output(outputs))
        print(file_list("heat map", [path.with_suffix("." + ext) for ext in outputs.formats]),
              file=out)
        if outputs.show and plotting.display_available():
            plotting.show()
    if outputs.json:                 # one entry per cell, like the runs of a question
        write_json(outputs.json, result.summaries)
        print(f"JSON written to {outputs.json}", file=out)
    return EXIT_DIVERGED if result.diverged.any() else EXIT_OK


def stub_message(exc):
    """'Problem A-2: complete Quadrotor_2D.cascaded_control (aerial_mobility/...py:153)'."""
    frame = traceback.extract_tb(exc.__traceback__)[-1]
    path, root = Path(frame.filename).resolve(), Path(__file__).resolve().parents[2]
    where = path.relative_to(root) if path.is_relative_to(root) else path
    return f"{exc} ({where}:{frame.lineno})"
