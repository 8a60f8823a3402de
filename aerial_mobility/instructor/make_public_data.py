"""Tabulate the instructor's solution for the public tests: ``tests/data/<problem>.npz``.

    python -m aerial_mobility.instructor.make_public_data [--check]

The public tests of a problem compare the student's functions of that problem with these
values (inputs and the reference's outputs, no formulas), so that a later problem's
tests never run the student's functions of an earlier one: a controller is checked along
a reference closed loop by *teacher forcing* (the vehicle is put in the tabulated state
x_k, its controller must answer the tabulated u_k), a model by replaying the reference
inputs. Every run here is noise-free; noise is tested by its statistics.

The files are committed (``numpy.savez`` without pickles); ``--check`` (and the test
``tests/instructor/test_public_data.py``) recomputes them and fails when they differ from
what the solution produces now. This file is instructor-only (left out of the release).
"""
import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from .. import quadrotor as q3d
from .. import quadrotor_2d as q2d
from .. import trajectories as traj
from ..math_utils import quat_multiply, quat_to_R

DATA = Path(__file__).resolve().parents[2] / "tests" / "data"
G = 9.81


def quiet(robot):
    robot.sigma_t = robot.sigma_r = 0.0
    return robot


def _gains(rng):
    return np.array([rng.uniform(1, 10), rng.uniform(1, 10), rng.uniform(10, 200),
                     rng.uniform(10, 200)])


def _set_gains(robot, gains):
    robot.K_P, robot.K_D, robot.K_Ptau, robot.K_Dtau = (float(g) for g in gains)


# ------------------------------------------------------------------ Part A
def state_2d(robot):
    return np.r_[robot.p, robot.v, robot.theta, robot.omega]


def put_2d(robot, x):
    robot.p, robot.v = np.array(x[0:2]), np.array(x[2:4])
    robot.theta, robot.omega = float(x[4]), float(x[5])


def random_states_2d(rng, n):
    x = np.column_stack([rng.uniform(-2, 2, (n, 2)), rng.uniform(-3, 3, (n, 2)),
                         rng.uniform(-1.2, 1.2, n), rng.uniform(-5, 5, n)])
    x[0] = 0.0                                         # hover itself
    return x


def step_dts(n):
    """The time step of each one-step case: dt = 0.01 s for the first 8 (the noise tests
    start from them), then 0.02 s and 0.005 s among the others (a model must read dt)."""
    dt = np.full(n, 0.01)
    dt[8::3], dt[9::3] = 0.02, 0.005
    return dt


def step_masses(n):
    """The mass of each tabulated case: the assignment's 0.027 kg, and 0.032 kg for every
    fourth case from 8 on (a function must read self.m, not a number kept from before)."""
    m = np.full(n, 0.027)
    m[10::4] = 0.032
    return m


J_2D, J_3D = 8.571710e-5, np.diag([8.571710e-5, 8.655602e-5, 15.261652e-5])


def a1():
    rng = np.random.default_rng(1701)
    n = 40
    x = random_states_2d(rng, n)
    u = rng.uniform(-0.1, 0.35, (n, 2))                # in and out of [umin, umax]
    u[0] = 0.027 * G / 2                               # hover input at hover
    dt, mass = step_dts(n), step_masses(n)
    inertia = np.where(mass == 0.027, J_2D, 9.6e-5)
    after, applied = [], []
    for k in range(n):
        robot = quiet(q2d.Quadrotor_2D())
        robot.dt, robot.m, robot.J = float(dt[k]), float(mass[k]), float(inertia[k])
        put_2d(robot, x[k])
        robot.dynamics(u[k].copy())
        after.append(state_2d(robot))
        applied.append(robot.u.copy())
    # replay: the inputs of a reference closed loop (setpoint, then a reset and a tilted
    # start), applied open loop to the model; the states after each step
    robot = quiet(q2d.Quadrotor_2D())
    inputs, states, starts = [], [], []
    for run, (p_d, start, steps) in enumerate((((1.0, 1.0), None, 200),
                                               ((-0.5, 0.3), (0.0, 0.0, 0.0, 0.0, 0.5, -1.0), 150))):
        robot.reset()
        if start is not None:
            put_2d(robot, start)
        starts.append(state_2d(robot))
        for _ in range(steps):
            cmd = robot.cascaded_control(np.array(p_d), np.zeros(2), np.zeros(2))
            inputs.append(cmd)
            robot.dynamics(cmd)
            states.append(np.r_[state_2d(robot), robot.u])
    return dict(step_x=x, step_u=u, step_dt=dt, step_m=mass, step_J=inertia,
                step_after=np.array(after),
                step_applied=np.array(applied), replay_u=np.array(inputs), replay_after=np.array(states),
                replay_starts=np.array(starts), replay_lengths=np.array([200, 150]))


def a2():
    rng = np.random.default_rng(1702)
    n = 60
    x = random_states_2d(rng, n)
    gains = np.array([_gains(rng) for _ in range(n)])
    demands = np.column_stack([rng.uniform(-2, 2, (n, 2)), rng.uniform(-2, 2, (n, 2)),
                               rng.uniform(-3, 3, (n, 2)), np.zeros((n, 2))])
    demands[::3, 5] = rng.uniform(-40, -15, len(demands[::3]))     # f_d,y < 0
    odd = np.arange(n) % 2 == 1                                    # A-5's feed-forward
    demands[odd, 6] = rng.uniform(-3, 3, odd.sum())
    demands[odd, 7] = rng.uniform(-30, 30, odd.sum())
    mass = step_masses(n)
    inertia = np.where(mass == 0.027, J_2D, 9.6e-5)
    u = []
    for k in range(n):
        robot = q2d.Quadrotor_2D()
        robot.m, robot.J = float(mass[k]), float(inertia[k])
        put_2d(robot, x[k])
        _set_gains(robot, gains[k])
        d = demands[k]
        u.append(robot.cascaded_control(d[0:2], d[2:4], d[4:6], d[6], d[7]))
    loops = {}
    # closed loops of the reference (noise off): the states the vehicle went through,
    # the demands it was given and the commands it answered
    t = 0.01 * np.arange(320)
    eight = traj.Figure8().update(t)
    poly = traj.FlatFeedforward(traj.RestToRest(2.0), G).update(0.01 * np.arange(201))
    runs = {
        "setpoint": (np.array([6.0, 4.0, 150.0, 25.0]),
                     np.column_stack([np.ones((250, 2)), np.zeros((250, 6))])),
        "figure8": (np.array([8.0, 5.0, 120.0, 20.0]),
                    np.column_stack([eight.p, eight.v, eight.a, np.zeros((320, 2))])),
        "poly_feedforward": (np.array([6.0, 4.0, 150.0, 25.0]),
                             np.column_stack([poly.p, poly.v, poly.a, poly.omega_d,
                                              poly.tau_d])),
    }
    for name, (g, dem) in runs.items():
        robot = quiet(q2d.Quadrotor_2D())
        _set_gains(robot, g)
        xs, us = [], []
        for d in dem:
            xs.append(state_2d(robot))
            cmd = robot.cascaded_control(d[0:2], d[2:4], d[4:6], d[6], d[7])
            us.append(cmd)
            robot.dynamics(cmd)
        loops[f"loop_{name}_gains"] = g
        loops[f"loop_{name}_x"] = np.array(xs)
        loops[f"loop_{name}_demands"] = dem
        loops[f"loop_{name}_u"] = np.array(us)
    return dict(x=x, gains=gains, m=mass, J=inertia, demands=demands, u=np.array(u), **loops)


def a3():
    rng = np.random.default_rng(1703)
    weights_Q = rng.uniform(0.5, 20, (8, 6))
    weights_R = rng.uniform(0.01, 2, (8, 2))
    K, x, p_d, u = [], [], [], []
    for i in range(8):
        robot = q2d.Quadrotor_2D()
        robot.set_lqr_weights(np.diag(weights_Q[i]), np.diag(weights_R[i]))
        K.append(robot.K_lqr)
        for _ in range(5):
            xi = random_states_2d(rng, 2)[1]
            pd = rng.uniform(-2, 2, 2)
            put_2d(robot, xi)
            x.append(xi)
            p_d.append(pd)
            u.append(robot.linear_control(pd))
    # teacher forcing along a reference LQR loop: a setpoint, then a reset and pi/4
    robot = quiet(q2d.Quadrotor_2D())
    Q, W = np.array([5.0, 8, 1, 1, 2, 0.2]), np.array([0.5, 0.01])
    robot.set_lqr_weights(np.diag(Q), np.diag(W))
    xs, pds, us = [], [], []
    for run, (pd, theta0, steps) in enumerate((((1.0, 1.0), 0.0, 200), ((-1.0, 0.5), math.pi / 4, 200))):
        robot.reset()
        robot.theta = theta0
        for _ in range(steps):
            xs.append(state_2d(robot))
            pds.append(pd)
            cmd = robot.linear_control(np.array(pd))
            us.append(cmd)
            robot.dynamics(cmd)
    return dict(Q=weights_Q, R=weights_R, K=np.array(K), x=np.array(x), p_d=np.array(p_d),
                u=np.array(u), loop_Q=Q, loop_R=W, loop_x=np.array(xs), loop_p_d=np.array(pds),
                loop_u=np.array(us))


def a4():
    rng = np.random.default_rng(1704)
    t = np.r_[0.0, math.pi / 2, rng.uniform(0, 4 * math.pi, 38)]
    ref = traj.Figure8().update(t)
    return dict(t=t, p=ref.p, v=ref.v, a=ref.a, j=ref.j, s=ref.s)


def a5():
    rng = np.random.default_rng(1705)
    n = 40
    a = rng.uniform(-8, 8, (n, 2))
    a[::4, 1] = rng.uniform(-30, -12, len(a[::4]))          # the thrust pointing down
    j, s = rng.uniform(-20, 20, (n, 2)), rng.uniform(-60, 60, (n, 2))
    theta, omega_d, tau_d = traj.flatness_2d(a, j, s, G)
    return dict(a=a, j=j, s=s, theta=theta, omega_d=omega_d, tau_d=tau_d)


# ------------------------------------------------------------------ Part B
def state_3d(robot):
    return np.r_[robot.p, robot.v, robot.q, robot.omega]


def put_3d(robot, x):
    robot.p, robot.v = np.array(x[0:3]), np.array(x[3:6])
    robot.q = np.array(x[6:10])
    robot.R = quat_to_R(robot.q)
    robot.omega = np.array(x[10:13])


def random_quaternion(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q * np.sign(q[0])


def upright_quaternion(rng):
    """Within 60 degrees of level, any yaw (the desired thrust axis points up)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle, yaw = rng.uniform(0, math.pi / 3), rng.uniform(-math.pi, math.pi)
    q_tilt = np.r_[math.cos(angle / 2), math.sin(angle / 2) * axis]
    return quat_multiply(np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]), q_tilt)


def random_states_3d(rng, n, upright=False):
    rows = []
    for _ in range(n):
        q = upright_quaternion(rng) if upright else random_quaternion(rng)
        rows.append(np.r_[rng.uniform(-2, 2, 3), rng.uniform(-3, 3, 3), q,
                          rng.uniform(-4, 4, 3)])
    return np.array(rows)


def b1():
    rng = np.random.default_rng(1711)
    n = 40
    x = random_states_3d(rng, n)
    x[0] = np.r_[np.zeros(6), 1.0, 0, 0, 0, np.zeros(3)]
    d = rng.uniform(-1, 1, (n, 3))
    d[::2] = 0.0
    u = rng.uniform(-0.05, 0.17, (n, 4))
    u[0] = 0.027 * G / 4
    dt, mass = step_dts(n), step_masses(n)
    after, applied = [], []
    for k in range(n):
        robot = quiet(q3d.Quadrotor())
        robot.dt, robot.m = float(dt[k]), float(mass[k])
        put_3d(robot, x[k])
        robot.d = d[k].copy()
        robot.dynamics(u[k].copy())
        after.append(state_3d(robot))
        applied.append(robot.u.copy())
    spiral = traj.Spiral(traj.YawRamp(math.pi / 3, 3.0)).update(0.01 * np.arange(300))
    robot = quiet(q3d.Quadrotor())
    inputs, states, dist = [], [], []
    for run, steps in enumerate((300, 150)):
        robot.reset()
        for k in range(steps):
            robot.d = np.array([0.5, math.sin(robot.t), 1.0])
            dist.append(robot.d.copy())
            cmd = robot.cascaded_control(spiral.p[k], spiral.v[k], spiral.a[k], spiral.yaw[k])
            inputs.append(cmd)
            robot.dynamics(cmd)
            states.append(np.r_[state_3d(robot), robot.u])
    return dict(step_x=x, step_d=d, step_u=u, step_dt=dt, step_m=mass, step_after=np.array(after),
                step_applied=np.array(applied), replay_u=np.array(inputs),
                replay_d=np.array(dist), replay_after=np.array(states),
                replay_lengths=np.array([300, 150]))


def f_d_3d(x, gains, demand):
    """The desired acceleration f_d of B-2 at state x with ``gains`` and ``demand``."""
    return (np.array([0.0, 0.0, G]) + demand[6:9] - gains[0] * (x[0:3] - demand[0:3])
            - gains[1] * (x[3:6] - demand[3:6]))


def b2():
    rng = np.random.default_rng(1712)
    n = 60
    x = random_states_3d(rng, n, upright=True)
    gains = np.array([_gains(rng) for _ in range(n)])
    demands = np.column_stack([rng.uniform(-0.8, 0.8, (n, 3)), rng.uniform(-1, 1, (n, 3)),
                               rng.uniform(-3, 3, (n, 3)), rng.uniform(-math.pi, math.pi, n)])
    for k in range(0, n, 5):                               # f_d straight up: no tilt
        demands[k, 0:2], demands[k, 3:5], demands[k, 6:8] = x[k, 0:2], x[k, 3:5], 0.0
    redraw = np.random.default_rng(1713)
    for k in range(n):       # the homework's domain: f_d up (e3 . z_d^E > 0, rotors only push)
        while f_d_3d(x[k], gains[k], demands[k])[2] <= 0.2 * np.linalg.norm(
                f_d_3d(x[k], gains[k], demands[k])):
            demands[k, 8] = redraw.uniform(0.0, 3.0)       # a_d,z up ...
            demands[k, 2] = redraw.uniform(x[k, 2] - 0.8, x[k, 2] + 0.8)   # ... p_d,z near p_z
            demands[k, 5] = redraw.uniform(x[k, 5] - 1.0, x[k, 5] + 1.0)   # ... v_d,z near v_z
    mass = step_masses(n)
    inertia = np.array([J_3D if m == 0.027 else 1.1 * J_3D for m in mass])
    u = []
    for k in range(n):
        robot = q3d.Quadrotor()
        robot.m, robot.J = float(mass[k]), inertia[k].copy()
        put_3d(robot, x[k])
        _set_gains(robot, gains[k])
        dm = demands[k]
        u.append(robot.cascaded_control(dm[0:3], dm[3:6], dm[6:9], dm[9]))
    t = np.r_[0.0, math.pi / 4, rng.uniform(0, 10, 30)]
    spiral = traj.Spiral().update(t)
    out = dict(x=x, gains=gains, m=mass, J=inertia, demands=demands, u=np.array(u), spiral_t=t, spiral_p=spiral.p,
               spiral_v=spiral.v, spiral_a=spiral.a)
    ramp = traj.Spiral(traj.YawRamp(math.pi / 3, 3.0)).update(0.01 * np.arange(300))
    runs = {"spiral_yaw_ramp": np.column_stack([ramp.p, ramp.v, ramp.a, ramp.yaw]),
            "yawed_setpoint": np.column_stack([np.ones((250, 3)), np.zeros((250, 6)),
                                               np.full(250, 0.8)])}
    for name, dem in runs.items():
        robot = quiet(q3d.Quadrotor())
        xs, us = [], []
        for dm in dem:
            xs.append(state_3d(robot))
            cmd = robot.cascaded_control(dm[0:3], dm[3:6], dm[6:9], dm[9])
            us.append(cmd)
            robot.dynamics(cmd)
        out[f"loop_{name}_x"], out[f"loop_{name}_demands"] = np.array(xs), dem
        out[f"loop_{name}_u"] = np.array(us)
    return out


#: B-3's two runs (reset() between): K_I, A_s, lpf_alpha and dt all change between them,
#: so that an estimator which keeps any of them from an earlier call is seen.
B3_SETTINGS = ((2.5, -1.5, 0.4, 0.01), (5.0, -3.0, 0.1, 0.005))


def b3():
    """The estimators along reference closed loops (a saturating setpoint, then the spiral,
    a reset in the middle), time-variant disturbance: per step the state the estimator
    saw, the last applied u, p_d, the command u and d_hat after the estimator's update."""
    spiral = traj.Spiral().update(0.01 * np.arange(400))
    out = {}
    for method in ("integral", "l1"):
        robot = quiet(q3d.Quadrotor())
        robot.adaptive = method
        xs, last_u, p_ds, cmds, d_hats, resets = [], [], [], [], [], []
        for run, steps in enumerate((300, 160)):
            robot.reset()
            K_I, A_s, lpf_alpha, dt = B3_SETTINGS[run]
            robot.K_I, robot.dt = K_I, dt          # dt before A_s: A_s's setter drops the
            robot.A_s, robot.lpf_alpha = A_s, lpf_alpha   # cached L1 gain
            for k in range(steps):
                robot.d = np.array([0.5, math.sin(robot.t), math.cos(math.sqrt(2) * robot.t)])
                if k < 180:
                    p_d, v_d, a_d = np.array([2.0, 2.0, 3.0]), np.zeros(3), np.zeros(3)
                else:
                    p_d, v_d, a_d = spiral.p[k], spiral.v[k], spiral.a[k]
                resets.append(k == 0)
                xs.append(state_3d(robot))
                last_u.append(robot.u.copy())
                p_ds.append(p_d)
                cmd = robot.adaptive_control(p_d, v_d, a_d, 0.0)
                cmds.append(cmd)
                d_hats.append(robot.d_hat.copy())
                robot.dynamics(cmd)
        out.update({f"{method}_x": np.array(xs), f"{method}_last_u": np.array(last_u),
                    f"{method}_p_d": np.array(p_ds), f"{method}_u": np.array(cmds),
                    f"{method}_d_hat": np.array(d_hats), f"{method}_reset": np.array(resets)})
    out["settings"] = np.array(B3_SETTINGS)          # per run: K_I, A_s, lpf_alpha, dt
    return out


TABLES = {"A-1": a1, "A-2": a2, "A-3": a3, "A-4": a4, "A-5": a5, "B-1": b1, "B-2": b2,
          "B-3": b3}


def path(problem):
    return DATA / f"{problem.replace('-', '').lower()}.npz"


STUBS = DATA / "stubs.json"


def stubs():
    """``{problem: [{function, file, placeholder}, ...]}``: the stubs of each problem in the
    student release (what tests/conftest.py looks for to call a problem "not started")."""
    from .release import all_blocks
    out = {}
    for b in all_blocks():
        entry = {"function": b.function, "file": b.path, "placeholder": b.placeholder}
        if entry not in out.setdefault(b.problem.split(" ")[0], []):
            out[b.problem.split(" ")[0]].append(entry)
    return out


def stubs_text():
    return json.dumps(stubs(), indent=1, sort_keys=True) + "\n"


def tables():
    """``{problem: {name: array}}`` as the solution computes them now."""
    return {problem: make() for problem, make in TABLES.items()}


def differences(problem, fresh):
    """Names whose committed value differs from ``fresh`` (or is missing / extra)."""
    with np.load(path(problem), allow_pickle=False) as saved:
        names = set(saved.files) | set(fresh)
        return sorted(n for n in names if n not in saved.files or n not in fresh
                      or saved[n].shape != np.shape(fresh[n])
                      or not np.allclose(saved[n], fresh[n], rtol=1e-12, atol=1e-14))


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m aerial_mobility.instructor.make_public_data",
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="compare with the committed files instead of writing them")
    args = parser.parse_args(argv)
    bad = 0
    for problem, fresh in tables().items():
        if args.check:
            diff = differences(problem, fresh) if path(problem).exists() else ["(missing)"]
            bad += bool(diff)
            print(f"{problem}: {'differs: ' + ', '.join(diff) if diff else 'up to date'}")
        else:
            DATA.mkdir(parents=True, exist_ok=True)
            np.savez(path(problem), **{k: np.asarray(v, dtype=float) for k, v in fresh.items()})
            print(f"{problem}: wrote {path(problem).relative_to(DATA.parents[1])}")
    if args.check:
        same = STUBS.exists() and STUBS.read_text() == stubs_text()
        bad += not same
        print(f"stubs: {'up to date' if same else 'differs'}")
    else:
        STUBS.write_text(stubs_text())
        print(f"stubs: wrote {STUBS.relative_to(DATA.parents[1])}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
