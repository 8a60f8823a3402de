"""What the public tests tell a student: one short paragraph per failure.

The tests of a problem compare the student's functions of that problem with values
tabulated from the instructor's solution (``tests/data/<problem>.npz``: inputs and
outputs, no formulas). A failure names the function, the input (state, time, gains), the
first quantity that differs, expected against got, and for a run the step at which it
departs from the reference. It is raised with ``pytest.fail(..., pytrace=False)``: no
traceback wall. Each run of the student's vehicle is one ``Sequence`` (tests/sequence.py;
one round trip under the grader), run by ``run_sequence`` and compared afterwards.
"""
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data"
RTOL, ATOL = 1e-7, 1e-10              # one call: the same formulas up to round-off
LOOP_RTOL, LOOP_ATOL = 1e-6, 1e-8     # a few hundred steps


def table(problem):
    """The tabulated reference values of ``problem`` ('A-2') as ``{name: array}``."""
    with np.load(DATA / f"{problem.replace('-', '').lower()}.npz", allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


def fmt(value):
    """A short, readable rendering of a number or an array."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return repr(value)
    if arr.ndim == 0:
        return f"{float(arr):.6g}"
    with np.printoptions(precision=6, suppress=False, threshold=20, linewidth=200):
        return np.array2string(arr, separator=", ")


def describe(**inputs):
    """'name = value, ...' for the inputs of a call."""
    return ", ".join(f"{name} = {fmt(value)}" for name, value in inputs.items())


def differs(got, want, rtol=RTOL, atol=ATOL):
    """Why ``got`` is not ``want`` (shape, non-finite, values), or ''."""
    try:
        got_arr = np.asarray(got, dtype=float)
    except (TypeError, ValueError):
        return f"not a number or an array of numbers ({type(got).__name__})"
    want = np.asarray(want, dtype=float)
    if got_arr.shape != want.shape:
        return f"shape {got_arr.shape}, expected {want.shape}"
    if not np.all(np.isfinite(got_arr)):
        return "not finite"
    if not np.allclose(got_arr, want, rtol=rtol, atol=atol):
        return "values differ"
    return ""


def fail(text):
    """Fail the test with ``text`` only (no traceback)."""
    pytest.fail(text, pytrace=False)


def run_sequence(seq, what=""):
    """Run the Sequence ``seq`` (one round trip under the grader): its results.

    When an op raises, the test fails with one paragraph naming the method, the exception
    and the step it belongs to (the label of ``seq.mark``); ``NotImplementedError`` of a
    stub goes through unchanged (the problem is "not started").
    """
    try:
        return seq.run()
    except NotImplementedError:
        raise
    except Exception as exc:
        index = getattr(exc, "batch_index", None)
        if index is None:
            raise
        op, step = seq.ops[index], getattr(exc, "batch_step", None)
        if op[0] == "steps":                  # the program entry of that step
            op = op[2][exc.batch_part] if step is not None else ("steps", "its results")
        owner = type(seq.obj).__name__
        action = {"call": f"{owner}.{op[1]}", "set": f"setting {owner}.{op[1]}",
                  "get": f"reading {owner}.{op[1]}", "steps": f"sending {owner}'s results"
                  }[op[0]]
        label = seq.label_of(index, step)
        at = f" at {label}" if label is not None else ""
        fail(f"{action} raised {type(exc).__name__}: {exc}{at}{what}.")


def check_call(function, inputs, quantities, rtol=RTOL, atol=ATOL, where=""):
    """Fail with one paragraph at the first of ``quantities`` that differs.

    ``quantities``: ``[(name, got, expected), ...]`` in the order they are computed.
    """
    for name, got, want in quantities:
        why = differs(got, want, rtol, atol)
        if why:
            fail(f"{function}{where} with {describe(**inputs)}: {name} is {fmt(got)}, expected "
                 f"{fmt(want)} ({why}).")


def check_calls(function, cases):
    """``check_call`` for each ``(inputs, quantities, where, rtol, atol)`` of ``cases``, in
    order: all at once when every quantity agrees, else one by one (so that the failure
    named is the first that check_call meets)."""
    groups = {}
    for _, quantities, _, rtol, atol in cases:
        groups.setdefault((rtol, atol), []).append(quantities)
    if all(agree_at_every_step(group, _close(rtol, atol)) for (rtol, atol), group in groups.items()):
        return
    for inputs, quantities, where, rtol, atol in cases:
        check_call(function, inputs, quantities, rtol, atol, where)


def _close(rtol, atol):
    """``differs`` finds nothing, for arrays of every step at once."""
    return lambda got, want: (np.all(np.isfinite(got))
                              and np.allclose(got, want, rtol=rtol, atol=atol))


def check_sequence(function, label, steps, rtol=LOOP_RTOL, atol=LOOP_ATOL):
    """Teacher forcing or replay along a tabulated run: ``steps`` yields, per step k,
    ``(t, inputs, [(name, got, expected), ...])``; fails at the first step that departs."""
    steps = [(t, inputs, list(quantities)) for t, inputs, quantities in steps]
    if agree_at_every_step([quantities for _, _, quantities in steps], _close(rtol, atol)):
        return len(steps)                      # as differs() finds them, all at once
    n = 0
    for k, (t, inputs, quantities) in enumerate(steps):
        n = k + 1
        for name, got, want in quantities:
            why = differs(got, want, rtol, atol)
            if why:
                fail(f"{function} departs from the reference {label} at step {k} "
                     f"(t = {t:.2f} s) with {describe(**inputs)}: {name} is {fmt(got)}, "
                     f"expected {fmt(want)} ({why}).")
    return n


def agree_at_every_step(steps, agree):
    """Does every ``(name, got, want)`` of every step agree? ``agree(got, want)`` judges one
    quantity at all steps at once (float arrays of one shape). False also when the steps
    cannot be stacked: then going step by step says where and why."""
    if not steps or any(len(q) != len(steps[0]) for q in steps):
        return False
    for j in range(len(steps[0])):
        try:
            got = np.asarray([q[j][1] for q in steps], dtype=float)
            want = np.asarray([q[j][2] for q in steps], dtype=float)
        except (TypeError, ValueError):
            return False
        if got.shape != want.shape or not agree(got, want):
            return False
    return True


def noise_statistics(residuals, state_of, names, scales, p_fail=1e-6):
    """Why one-step residuals are not independent zero-mean normal noise, or ''.

    ``residuals`` (n, k): the noisy value after one step minus the noise-free reference
    value; ``state_of`` (n,) the index of the tabulated state each sample started from;
    ``scales`` the expected standard deviation of each column (``dt sigma``). Every bound
    is chosen from the distribution of its statistic so that correct noise fails with
    probability below ``p_fail`` over all statistics together: means (normal), variances
    (chi-square), correlations (normal, Fisher), excess kurtosis (9 of its standard
    deviations: its tail is heavier than normal).
    """
    import scipy.stats
    z = np.asarray(residuals, dtype=float) / np.asarray(scales, dtype=float)
    n, k = z.shape
    states = np.unique(state_of)
    count = k * (3 + len(states)) + k * (k - 1) // 2
    p_each = p_fail / count
    z_bound = scipy.stats.norm.isf(p_each / 2)
    for i in states:                       # a bias at one state: a deterministic difference
        rows = z[state_of == i]
        mean = rows.mean(axis=0)
        bad = np.abs(mean) > z_bound / np.sqrt(len(rows))
        if bad.any():
            c = int(np.argmax(bad))
            return (i, f"the mean of {names[c]} over {len(rows)} noisy steps is off the "
                       f"noise-free reference by {fmt(mean[c] * scales[c])} (noise of standard "
                       f"deviation {fmt(scales[c])} averages out to within "
                       f"{fmt(z_bound / np.sqrt(len(rows)) * scales[c])}): not noise")
    low = scipy.stats.chi2.ppf(p_each / 2, n - 1) / (n - 1)
    high = scipy.stats.chi2.isf(p_each / 2, n - 1) / (n - 1)
    var = z.var(axis=0, ddof=1)
    for c in range(k):
        if not low <= var[c] <= high:
            return (None, f"the noise on {names[c]} has standard deviation "
                          f"{fmt(np.sqrt(var[c]) * scales[c])}, expected {fmt(scales[c])} "
                          f"(within {fmt(np.sqrt(low) * scales[c])} .. "
                          f"{fmt(np.sqrt(high) * scales[c])} over {n} steps)")
    corr = np.corrcoef(z, rowvar=False)
    r_bound = np.tanh(z_bound / np.sqrt(n - 3))
    for a in range(k):
        for b in range(a + 1, k):
            if abs(corr[a, b]) > r_bound:
                return (None, f"the noise on {names[a]} and on {names[b]} is correlated "
                              f"(correlation {corr[a, b]:.3f}; independent draws stay within "
                              f"+-{r_bound:.3f} over {n} steps)")
    kurt = scipy.stats.kurtosis(z, axis=0)
    k_bound = 9 * np.sqrt(24.0 / n)
    for c in range(k):
        if abs(kurt[c]) > k_bound:
            return (None, f"the noise on {names[c]} is not normal (excess kurtosis "
                          f"{kurt[c]:.2f}, a normal draw stays within +-{k_bound:.2f} over "
                          f"{n} steps)")
    return (None, "")
