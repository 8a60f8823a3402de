"""Shared by the hidden tests: the instructor's reference implementation and mixed vehicles.

The grader puts the instructor's solution next to the graded copy as the package
``am_reference`` (a separate name: every ``aerial_mobility`` module still comes from the
student). A test of one problem compares the student's functions of that problem with the
reference and, where it needs another problem's function (a closed loop of A-2 needs the
A-1 model), takes the reference's: a slip is charged to its own problem only.
"""
import numpy as np

import aerial_mobility.quadrotor as student_3d
import aerial_mobility.quadrotor_2d as student_2d
import aerial_mobility.trajectories as student_traj
import am_reference.quadrotor as ref_3d
import am_reference.quadrotor_2d as ref_2d
import am_reference.trajectories as ref_traj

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


def check(results):
    """Fail with the first mismatching label (and a count of the others)."""
    problems = [r for r in results if r]
    assert not problems, problems[0] + (f" (and {len(problems) - 1} more mismatches)"
                                        if len(problems) > 1 else "")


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
                sigmas, names, split):
    """One-step noise statistics of the student's model (see tests/feedback.py): from each
    state, ``per_state`` noisy steps of the student's vehicle against the noise-free step
    of the reference. ``split(robot)`` -> (exact part, noisy part) of the state after a
    step; the exact part (p, attitude, u) must equal the reference, the noisy part must be
    the reference plus independent normal noise of standard deviation ``sigmas``."""
    from feedback import noise_statistics
    robot = make_student()
    residuals, origin = [], []
    for i, (x, u) in enumerate(zip(states, inputs)):
        ref = quiet(make_reference())
        put_state(ref, x)
        ref.dynamics(np.array(u))
        want_exact, want_noisy = split(ref)
        for n in range(per_state):
            put_state(robot, x)
            robot.dynamics(np.array(u))
            got_exact, got_noisy = split(robot)
            if n == 0:
                check([mismatches(f"{label}, noise on (state {i}): p, attitude and u", got_exact,
                                  want_exact)])
            residuals.append(np.asarray(got_noisy, dtype=float) - want_noisy)
            origin.append(i)
    at, why = noise_statistics(np.array(residuals), np.array(origin), names, sigmas)
    assert not why, f"{label}, noise on{f' (state {at})' if at is not None else ''}: {why}"


def compare_runs(label, got, want, rtol=LOOP_RTOL, atol=LOOP_ATOL):
    """'' when two logs agree, else the first step where they part."""
    if got.shape != want.shape:
        return f"{label}: {got.shape[0]} steps logged, expected {want.shape[0]}"
    bad = ~np.isclose(got, want, rtol=rtol, atol=atol) | (np.isnan(got) != np.isnan(want))
    if not bad.any():
        return ""
    k = int(np.argmax(bad.any(axis=1)))
    return f"{label}: the run departs from the reference at step {k + 1} of {len(got)}"


# Closed loops without callbacks: under the grader the student's objects live in another
# process, so instead of mixing classes the two halves of a loop run on two vehicles whose
# state is copied each step (the same numbers as one mixed vehicle, far fewer round trips).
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
    return np.concatenate([np.ravel(state[name]) for name in names])


def fly_model(student, law_vehicle, control, n, names, disturbance=None, t0=0.0):
    """The student's model under a reference law: each step ``law_vehicle`` (a reference
    instance with the law's settings) is put in the student's state and answers
    ``control(law_vehicle, k, t)``; the student's ``dynamics`` applies it. The log holds the
    student's state (and u) after each step."""
    names = tuple(names)
    state = read_state(student, names)
    log = []
    for k in range(n):
        t = t0 + 0.01 * k
        put_state(law_vehicle, state)
        if disturbance is not None:
            law_vehicle.d = disturbance(t)
            student.d = disturbance(t)
        u = control(law_vehicle, k, t)
        student.dynamics(np.asarray(u, dtype=float))
        state = read_state(student, names + ("u",))
        log.append(flatten(state, names + ("u",)))
        state.pop("u")
    return np.array(log)


def fly_law(model, student, control, n, names, disturbance=None, extra=()):
    """A law of the student's on the reference model: each step the student's vehicle is put
    in the state of ``model`` (a reference instance; its last applied ``u`` too) and answers
    ``control(student, k, t)``; the model's ``dynamics`` applies it. The log holds the
    model's state, the command and ``extra`` attributes of the student's vehicle."""
    names = tuple(names)
    log = []
    for k in range(n):
        t = float(model.t)
        if disturbance is not None:
            model.d = disturbance(t)
        put_state(student, read_state(model, names + ("u",)))
        u = np.asarray(control(student, k, t), dtype=float)
        more = [np.ravel(np.asarray(getattr(student, name), dtype=float)) for name in extra]
        model.dynamics(u)
        log.append(np.concatenate([flatten(read_state(model, names), names), u, *more]))
    return np.array(log)
