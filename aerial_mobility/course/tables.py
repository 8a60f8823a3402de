"""The result tables: one row per run (variant, the parameters that differ, metrics),
as aligned text for the terminal and as Markdown for the report.

The terminal table is cut into blocks of columns that fit 120 characters
(:func:`terminal_table`). A row shows a metric as a number, as ``mean ± std`` over
seeds, or as '—' where it does not apply (an axis without a step) or the run diverged.
"""
import math

from .runs import AXES, param_text

# the peak attitude (A-3's Q weights; how far the 3D vehicle tilts): key, header, scale
PEAKS = {"2d": (("theta", "peak |theta| (rad)", 1.0), ("omega", "peak |omega| (rad/s)", 1.0)),
         "3d": (("tilt", "peak tilt (deg)", 180.0 / math.pi),)}


def _cell(mean, std=None, fmt="{:.3g}", scale=1.0):
    if mean is None:
        return "—"
    text = fmt.format(mean * scale)
    if std is None:
        return text
    std_fmt = fmt if fmt.endswith("f}") else "{:.2g}"     # fixed decimals, else 2 digits
    return f"{text} ± {std_fmt.format(std * scale)}"


def table(summaries, vehicle):
    """``(header, rows)`` for a list of :class:`~aerial_mobility.course.experiments.Summary`."""
    axes = AXES[vehicle]
    keys = []
    for s in summaries:
        keys += [k for k in s.run.params if k not in keys]
    text = lambda s, k: param_text(s.run.params[k]) if k in s.run.params else ""
    differing = [k for k in keys
                 if len({text(s, k) for s in summaries}) > 1 or len(summaries) == 1]
    seeds = any(s.n_seeds > 1 for s in summaries)
    header = (["variant"] + differing + [f"rise {a} (s)" for a in axes]
              + [f"overshoot {a} (%)" for a in axes] + [f"RMSE {a} (m)" for a in axes]
              + ["RMSE (m)", "energy (N^2)", "saturated (%)"]
              + [label for _, label, _ in PEAKS[vehicle]]
              + (["seeds (diverged)"] if seeds else []))
    rows = []
    for s in summaries:
        m = s.metrics or {"rise_time": {}, "overshoot_pct": {}, "rmse": {}}
        sd = s.std or {"rise_time": {}, "overshoot_pct": {}, "rmse": {}}
        get = lambda d, group, axis: (d.get(group) or {}).get(axis)
        row = [s.run.variant + (" (DIVERGED)" if s.diverged else "")]
        row += [text(s, k) for k in differing]
        row += [_cell(get(m, "rise_time", a), get(sd, "rise_time", a)) for a in axes]
        row += [_cell(get(m, "overshoot_pct", a), get(sd, "overshoot_pct", a), "{:.1f}")
                for a in axes]
        row += [_cell(get(m, "rmse", a), get(sd, "rmse", a), "{:.4f}") for a in axes]
        row += [_cell(get(m, "rmse", "combined"), get(sd, "rmse", "combined"), "{:.4f}"),
                _cell(m.get("energy"), sd.get("energy"), "{:.4g}"),
                _cell(m.get("saturation"), sd.get("saturation"), "{:.1f}", 100.0)]
        row += [_cell(get(m, "peak_attitude", key), get(sd, "peak_attitude", key), "{:.3g}", scale)
                for key, _, scale in PEAKS[vehicle]]
        if seeds:
            row.append(f"{s.n_seeds} ({s.n_diverged})")
        rows.append(row)
    return header, rows


def text_table(header, rows):
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()
    return "\n".join([line(header), line(["-" * w for w in widths])] + [line(r) for r in rows])


TERMINAL_WIDTH = 120      # characters: the terminal table is split into blocks that fit


def terminal_table(header, rows, width=TERMINAL_WIDTH):
    """:func:`text_table` in blocks of columns at most ``width`` characters wide, each
    block led by the first column (the variant); JSON and the report keep one table."""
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
