"""The result tables: one row per run (variant, the parameters that differ, metrics),
as aligned text for the terminal and as Markdown for the report.

The terminal table is cut into blocks of columns that fit the terminal (at most 120
characters, :func:`terminal_table`). A row shows a metric as a number, as
``mean ± std`` over seeds, or as '—' where it does not apply (an axis without a step,
a parameter the run does not have) or the run diverged. Each column has one precision
rule (fixed decimals: :data:`DECIMALS`) and its unit in the header; both vehicles use
the same unit for a kind of quantity (:data:`UNITS`, printed above the table).
"""
import shutil
import textwrap
from pathlib import Path

from .runs import AXES, param_text

#: One unit per kind of quantity, for both vehicles (the line above every table).
UNITS = "units: m, s, rad, rad/s, N; gains K_P, K_Ptau 1/s², K_D, K_Dtau 1/s, K_I 1/s³, A_s 1/s"

# the peak attitude (A-3's Q weights; how far the 3D vehicle tilts): key, header, scale
PEAKS = {"2d": (("theta", "peak |theta| (rad)", 1.0), ("omega", "peak |omega| (rad/s)", 1.0)),
         "3d": (("tilt", "peak tilt (rad)", 1.0),)}

#: Decimals per metric column (one rule per column).
DECIMALS = {"rise": 2, "overshoot": 1, "rmse": 4, "energy": 4, "saturated": 1, "peak": 3}

#: The headers of the parameter columns, with their units.
PARAM_HEADERS = {"setpoint": "setpoint (m)", "gains": "gains (1/s², 1/s, 1/s², 1/s)",
                 "theta0": "theta0 (rad)", "T": "T (s)", "total_time": "total_time (s)",
                 "K_I": "K_I (1/s³)", "A_s": "A_s (1/s)", "lpf_alpha": "lpf_alpha (-)",
                 "Q": "Q diagonal (-)", "R": "R diagonal (-)", "K_P": "K_P (1/s²)",
                 "K_D": "K_D (1/s)", "K_Ptau": "K_Ptau (1/s²)", "K_Dtau": "K_Dtau (1/s)"}


def terminal_width():
    """The columns the scripts' lines may use: the terminal's, at most 120."""
    return max(40, min(TERMINAL_WIDTH, shutil.get_terminal_size((TERMINAL_WIDTH, 24)).columns))


def wrap(text, width=None, indent="  "):
    """``text`` on lines of at most ``width`` (:func:`terminal_width`) characters, the
    continuation lines indented; a long path is broken only at its separators."""
    return textwrap.fill(text, width or terminal_width(), subsequent_indent=indent,
                         break_on_hyphens=False, break_long_words=True)


def file_list(head, paths):
    """``'figures (png, pdf) in figures/: a, b, c'``: the files' names once, their folder
    and formats once, wrapped to the terminal."""
    paths = [Path(p) for p in paths]
    folders = sorted({str(p.parent) for p in paths})
    stems = list(dict.fromkeys(p.stem for p in paths))
    exts = list(dict.fromkeys(p.suffix[1:] for p in paths))
    where = folders[0] + "/" if len(folders) == 1 else ", ".join(f + "/" for f in folders)
    return wrap(f"{head} ({', '.join(exts)}) in {where}: {', '.join(stems)}")


def _cell(mean, std=None, decimals=3, scale=1.0):
    if mean is None:
        return "—"
    text = f"{mean * scale:.{decimals}f}"
    if std is None:
        return text
    return f"{text} ± {std * scale:.{decimals}f}"


def table(summaries, vehicle):
    """``(header, rows)`` for a list of :class:`~aerial_mobility.course.experiments.Summary`."""
    axes = AXES[vehicle]
    keys = []
    for s in summaries:
        keys += [k for k in s.run.params if k not in keys]
    text = lambda s, k: param_text(s.run.params[k]) if k in s.run.params else "—"
    differing = [k for k in keys
                 if len({text(s, k) for s in summaries}) > 1 or len(summaries) == 1]
    seeds = any(s.n_seeds > 1 for s in summaries)
    header = (["variant"] + [PARAM_HEADERS.get(k, k) for k in differing]
              + [f"rise {a} (s)" for a in axes]
              + [f"overshoot {a} (%)" for a in axes] + [f"RMSE {a} (m)" for a in axes]
              + ["RMSE (m)", "energy (N²)", "saturated (%)"]
              + [label for _, label, _ in PEAKS[vehicle]]
              + (["seeds (diverged)"] if seeds else []))
    rows = []
    for s in summaries:
        m = s.metrics or {"rise_time": {}, "overshoot_pct": {}, "rmse": {}}
        sd = s.std or {"rise_time": {}, "overshoot_pct": {}, "rmse": {}}
        get = lambda d, group, axis: (d.get(group) or {}).get(axis)
        row = [s.run.variant + (" (DIVERGED)" if s.diverged else "")]
        row += [text(s, k) for k in differing]
        row += [_cell(get(m, "rise_time", a), get(sd, "rise_time", a), DECIMALS["rise"])
                for a in axes]
        row += [_cell(get(m, "overshoot_pct", a), get(sd, "overshoot_pct", a),
                      DECIMALS["overshoot"]) for a in axes]
        row += [_cell(get(m, "rmse", a), get(sd, "rmse", a), DECIMALS["rmse"]) for a in axes]
        row += [_cell(get(m, "rmse", "combined"), get(sd, "rmse", "combined"), DECIMALS["rmse"]),
                _cell(m.get("energy"), sd.get("energy"), DECIMALS["energy"]),
                _cell(m.get("saturation"), sd.get("saturation"), DECIMALS["saturated"], 100.0)]
        row += [_cell(get(m, "peak_attitude", key), get(sd, "peak_attitude", key),
                      DECIMALS["peak"], scale) for key, _, scale in PEAKS[vehicle]]
        if seeds:
            row.append(f"{s.n_seeds} ({s.n_diverged})")
        rows.append(row)
    return header, rows


def text_table(header, rows):
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()
    return "\n".join([line(header), line(["-" * w for w in widths])] + [line(r) for r in rows])


TERMINAL_WIDTH = 120      # characters: the terminal table is split into blocks that fit


def terminal_table(header, rows, width=None):
    """:func:`text_table` in blocks of columns at most ``width`` characters wide (default
    :func:`terminal_width`), each block led by the first column (the variant); JSON and
    the report keep one table."""
    width = width or terminal_width()
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    blocks, block, used = [], [], widths[0]
    for j in range(1, len(header)):
        if block and used + 2 + widths[j] > width:
            blocks.append(block)
            block, used = [], widths[0]
        block.append(j)
        used += 2 + widths[j]
    blocks.append(block)
    pick = lambda cells, block: [cells[0]] + [cells[j] for j in block]
    return "\n\n".join(text_table(pick(header, b), [pick(r, b) for r in rows]) for b in blocks)


def markdown_table(header, rows):
    escape = lambda c: str(c).replace("|", "\\|")
    lines = ["| " + " | ".join(escape(c) for c in header) + " |",
             "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(escape(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)
