"""Shared by the hidden tests: the instructor's reference implementation and mixed vehicles.

The grader puts the instructor's solution next to the graded copy as the package
``am_reference`` (a separate name: every ``aerial_mobility`` module still comes from the
student). A test of one problem compares the student's functions of that problem with the
reference and, where it needs another problem's function (a closed loop of A-2 needs the
A-1 model), takes the reference's: a slip is charged to its own problem only.
"""
import importlib

import numpy as np
import pytest

import am_reference.quadrotor as ref_3d
import am_reference.quadrotor_2d as ref_2d
import am_reference.trajectories as ref_traj
from feedback import agree_at_every_step, run_sequence
from sequence import Sequence, Steps, value


class _StudentModule:
    """The student's module ``name``, imported when a test first uses it (so that a test
    of one file never imports another: a slip in trajectories.py costs no A-1 point)."""

    def __init__(self, name):
        self._name = name

    def __getattr__(self, attr):
        return getattr(importlib.import_module(self._name), attr)


student_2d = _StudentModule("aerial_mobility.quadrotor_2d")
student_3d = _StudentModule("aerial_mobility.quadrotor")
student_traj = _StudentModule("aerial_mobility.trajectories")

RTOL, ATOL = 1e-7, 1e-10              # one step: the same formulas up to round-off
LOOP_RTOL, LOOP_ATOL = 1e-6, 1e-8     # a few hundred steps of a closed loop


def student_with(cls, **reference_methods):
    """A subclass of the student's ``cls`` whose named methods are the reference's."""
    return type(cls.__name__, (cls,), reference_methods)


def random_gains(rng):
    """Cascaded-control gains drawn in the assignment's hint ranges (1-10, 10-200)."""
    return dict(K_P=rng.uniform(1, 10), K_D=rng.uniform(1, 10),
                K_Ptau=rng.uniform(10, 200), K_Dtau=rng.uniform(10, 200))


def mismatches(label, got, want, rtol=RTOL, atol=ATOL):
    """'' when ``got`` matches ``want``, else one line saying where and by how much."""
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    if got.shape != want.shape:
        return f"{label}: shape {got.shape}, expected {want.shape}"
    bad = ~np.isclose(got, want, rtol=rtol, atol=atol)
    bad |= np.isnan(got) != np.isnan(want)
    if not bad.any():
        return ""
    err = np.nanmax(np.abs(got - want)) if np.isfinite(got).all() else float("nan")
    return f"{label}: {int(bad.sum())} of {bad.size} values differ (max abs error {err:.3g})"


def fail(text):
    """Fail with ``text`` only (no traceback, no assertion introspection)."""
    pytest.fail(text, pytrace=False)


def check(results):
    """Fail with the first mismatching label (and a count of the others)."""
    problems = [r for r in results if r]
    if problems:
        fail(problems[0] + (f" (and {len(problems) - 1} more mismatches)"
                            if len(problems) > 1 else ""))


def run(seq, what=""):
    """Run a Sequence of the student's vehicle (one round trip under the grader)."""
    return run_sequence(seq, what)


def values(results, refs):
    """{name: value} of the ``get`` ops ``refs`` ({name: Ref}) after a run."""
    return {name: value(results, ref) for name, ref in refs.items()}


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q * np.sign(q[0]) if q[0] != 0 else q


def quiet(robot):
    robot.sigma_t = robot.sigma_r = 0.0
    return robot


def fly(robot, control, n, disturbance=None):
    """``n`` steps of ``robot.dynamics(control(robot, k))``; the log of states and inputs."""
    log = []
    for k in range(n):
        if disturbance is not None:
            robot.d = disturbance(robot.t)
        u = control(robot, k)
        robot.dynamics(u)
        state = [robot.p, robot.v, robot.omega, robot.u]
        state.append([robot.theta] if hasattr(robot, "theta") else robot.R.ravel())
        if hasattr(robot, "d_hat"):
            state.append(robot.d_hat)
        log.append(np.concatenate([np.ravel(np.asarray(s, dtype=float)) for s in state]))
    return np.array(log)


def noise_check(label, make_student, make_reference, put_state, states, inputs, per_state,
                sigmas, names, split, seed):
    """One-step noise statistics of the student's model (see tests/feedback.py): from each
    state, ``per_state`` noisy steps of the student's vehicle (one Sequence) against the
    noise-free step of the reference. ``put_state(seq_or_robot, x)`` puts a state (records
    on a Sequence's steps); ``split(values)`` -> (exact part, noisy part) of {p, v, ...} after a
    step: the exact part (p, attitude, u) must equal the reference, the noisy part must be
    the reference plus independent normal noise of standard deviation ``sigmas``. The
    noise must come from ``self.rng``: ``reset(seed)`` replays the draws of
    ``make_student()`` (built with ``seed``), another seed draws others."""
    from feedback import noise_statistics
    read = ("p", "v", "omega", "u", "theta") if "2D" in label else ("p", "v", "omega", "u", "q", "R")
    robot = make_student()
    seq, refs = Sequence(robot), []
    steps = seq.steps()
    for i, (x, u) in enumerate(zip(states, inputs)):
        for n in range(per_state):
            steps.step(f"noisy step {n} from state {i}")
            put_state(steps, x)
            steps.call("dynamics", np.array(u))
            refs.append({name: steps.get(name) for name in read})
    replays = {}
    for other in (seed, seed + 1):
        seq.call("reset", seed=other)
        seq.put(sigma_t=robot_sigmas(robot)[0], sigma_r=robot_sigmas(robot)[1])
        replays[other] = []
        steps = seq.steps()
        for n in range(3):
            steps.step(f"noisy step {n} from state 0 after reset(seed={other})")
            put_state(steps, states[0])
            steps.call("dynamics", np.array(inputs[0]))
            replays[other].append({name: steps.get(name) for name in read})
    results = run(seq, f" ({label}, noise on)")
    residuals, origin, first = [], [], []
    for i, (x, u) in enumerate(zip(states, inputs)):
        ref = quiet(make_reference())
        put_state(ref, x)
        ref.dynamics(np.array(u))
        want_exact, want_noisy = split({name: getattr(ref, name) for name in read})
        for n in range(per_state):
            got_exact, got_noisy = split(values(results, refs[i * per_state + n]))
            if n == 0:
                check([mismatches(f"{label}, noise on (state {i}): p, attitude and u", got_exact,
                                  want_exact)])
            check([mismatches(f"{label}, noise on (state {i}): v and omega", got_noisy,
                              want_noisy, rtol=0.0, atol=1e300)])
            residuals.append(np.asarray(got_noisy, dtype=float) - want_noisy)
            origin.append(i)
            if i == 0 and n < 3:
                first.append(np.asarray(got_noisy, dtype=float))
    at, why = noise_statistics(np.array(residuals), np.array(origin), names, sigmas)
    if why:
        fail(f"{label}, noise on{f' (state {at})' if at is not None else ''}: {why}")
    again = [split(values(results, r))[1] for r in replays[seed]]
    if not all(np.array_equal(a, b) for a, b in zip(again, first)):
        fail(f"{label}: after reset(seed={seed}) the steps from state 0 draw other noise than "
             f"the vehicle built with seed {seed}: draw the noise from self.rng.")
    others = [split(values(results, r))[1] for r in replays[seed + 1]]
    if all(np.array_equal(a, b) for a, b in zip(others, first)):
        fail(f"{label}: after reset(seed={seed + 1}) the steps draw exactly the noise of seed "
             f"{seed}: draw the noise from self.rng (reset(seed) reseeds it).")


def robot_sigmas(robot):
    return float(robot.sigma_t), float(robot.sigma_r)


def compare_runs(label, got, want, rtol=LOOP_RTOL, atol=LOOP_ATOL):
    """'' when two logs agree, else the first step where they part."""
    if got.shape != want.shape:
        return f"{label}: {got.shape[0]} steps logged, expected {want.shape[0]}"
    bad = ~np.isclose(got, want, rtol=rtol, atol=atol) | (np.isnan(got) != np.isnan(want))
    if not bad.any():
        return ""
    k = int(np.argmax(bad.any(axis=1)))
    return f"{label}: the run departs from the reference at step {k + 1} of {len(got)}"


# Closed loops as teacher forcing: under the grader the student's objects live in another
# process. The reference flies the whole loop here (its model, its law); the student's
# function is then put, step by step, in the states the reference went through and must
# answer what the reference answered: one Sequence per run, compared afterwards. A
# function that departs anywhere along the loop fails at that step, and no other
# problem's function of the student's is ever needed.
STATE_2D = ("p", "v", "theta", "omega")
STATE_3D = ("p", "v", "q", "R", "omega")


def read_state(robot, names):
    """``{name: value}`` of ``robot`` (plain floats and fresh arrays)."""
    out = {}
    for name in names:
        value = getattr(robot, name)
        out[name] = np.array(value, dtype=float) if np.ndim(value) else float(value)
    return out


def put_state(robot, state):
    for name, value in state.items():
        setattr(robot, name, value.copy() if isinstance(value, np.ndarray) else value)


def flatten(state, names):
    return np.concatenate([np.ravel(np.asarray(state[name], dtype=float)) for name in names])


def reference_loop(model, law, n, names, disturbance=None, extra=()):
    """Fly the reference ``model`` under ``law(model, k, t)`` (a reference law) for ``n``
    steps: per step the state before it (``names``, the last applied ``u``, ``t``,
    ``step``, the disturbance ``d`` if any), the command, the state after it and the
    ``extra`` attributes of the model right after the law ran."""
    log = []
    for k in range(n):
        t = float(model.t)
        if disturbance is not None:
            model.d = disturbance(t)
        before = read_state(model, tuple(names) + ("u",))
        before.update(t=t, step=int(model.step))
        if disturbance is not None:
            before["d"] = np.array(model.d, dtype=float)
        u = np.array(law(model, k, t), dtype=float)
        more = {name: np.array(getattr(model, name), dtype=float) for name in extra}
        model.dynamics(u)
        log.append(dict(before=before, u=u, after=read_state(model, tuple(names) + ("u",)),
                        extra=more))
    return log


def force_model(seq, log, names, label, read=None):
    """Record on ``seq`` (the student's vehicle), as one steps op: per logged step, put the
    reference's state before it (``names``; and d) and apply the reference's command; read
    ``read`` (default ``names``) and u after it. Returns the refs, one {name: Ref} per step."""
    refs = []
    names_read = tuple(read or names)
    steps = seq.steps()
    for k, entry in enumerate(log):
        steps.step(f"step {k} (t = {entry['before']['t']:.2f} s) of {label}")
        steps.put(**{name: entry["before"][name] for name in names})
        if "d" in entry["before"]:
            steps.set("d", entry["before"]["d"])
        steps.call("dynamics", entry["u"])
        refs.append({name: steps.get(name) for name in names_read + ("u",)})
    return refs


def departs(label, pairs, log, rtol=LOOP_RTOL, atol=LOOP_ATOL):
    """'' when every ``(name, got, want)`` of every step agrees, else the first step (and
    quantity) where the student's function departs from the reference run."""
    pairs = [list(quantities) for quantities in pairs]
    if agree_at_every_step(pairs, lambda got, want: np.isclose(got, want, rtol=rtol,
                                                               atol=atol).all()):
        return ""                              # as mismatches() finds them, all at once
    for k, quantities in enumerate(pairs):
        for name, got, want in quantities:
            why = mismatches(name, got, want, rtol=rtol, atol=atol)
            if why:
                return (f"{label}: departs from the reference at step {k} (t = "
                        f"{log[k]['before']['t']:.2f} s) of {len(log)}: {why}")
    return ""


def model_departs(label, results, refs, log, names):
    """'' when every step of the student's model gave the reference's state after it."""
    pairs = ([(name, values(results, r)[name], e["after"][name]) for name in tuple(names) + ("u",)]
             for r, e in zip(refs, log))
    return departs(label, pairs, log)


def force_law(seq, log, names, call, label, extra=()):
    """Record on ``seq`` (the student's vehicle), as one steps op: per logged step, put the
    reference's state before it (its last applied u, t and step too) and record
    ``call(steps, k, entry)`` (the law, a Ref to its command); read ``extra`` after it.
    Returns [(command Ref, {extra})]."""
    refs = []
    steps = seq.steps()
    for k, entry in enumerate(log):
        steps.step(f"step {k} (t = {entry['before']['t']:.2f} s) of {label}")
        steps.put(**{name: entry["before"][name] for name in tuple(names) + ("u", "t", "step")})
        command = call(steps, k, entry)
        refs.append((command, {name: steps.get(name) for name in extra}))
    return refs


def law_departs(label, results, refs, log, extra=(), rtol=1e-7, atol=1e-10):
    """'' when the student's law answered the reference's command (and ``extra``) at every
    step of the reference run, else the first step where it did not."""
    pairs = ([("u", value(results, c), e["u"])]
             + [(name, value(results, more[name]), e["extra"][name]) for name in extra]
             for (c, more), e in zip(refs, log))
    return departs(label, pairs, log, rtol=rtol, atol=atol)
