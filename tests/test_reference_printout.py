"""Question 1 of both scripts against the assignment's reference printouts (SPEC section 2)."""
import re

import numpy as np
import pytest

# The assignment's numbers (SPEC.md section 2), typed in from the sheet.
REFERENCE_2D = """
pos: [0. 0.]
vel: [0.     0.0545]
theta: 0.0
omega: 0.1487801150528891
pos: [-0.00074911  0.02996508]
vel: [-0.03744681  0.59866976]
theta: 0.08182906327908901
omega: 1.6365812655817802
pos: [-0.01354985  0.11368547]
vel: [-0.3000653   1.11769881]
theta: 0.31243824161106704
omega: 3.1243824161106697
"""
REFERENCE_3D = """
pos: [0. 0. 0.]
vel: [0.     0.     0.0327]
quaternion: [1. 0. 0. 0.]
omega: [2.97560230e-01 5.01040677e-17 1.54269014e-02]
pos: [ 2.40553113e-06 -1.28359065e-03  1.79510018e-02]
vel: [ 2.05606214e-04 -6.41192722e-02  3.56855592e-01]
quaternion: [9.96644885e-01 8.17371282e-02 1.46189822e-04 4.24186640e-03]
omega: [3.27313302 0.0136595  0.16969186]
pos: [ 0.00019429 -0.02303064  0.06606604]
vel: [ 0.00683764 -0.50468237  0.595935  ]
quaternion: [0.95145924 0.30734012 0.00232097 0.01618546]
omega: [6.24783997 0.101806   0.32383767]
"""
NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def parse(text):
    """[(label, values)] for every 'label: numbers' line."""
    rows = []
    for line in text.splitlines():
        m = re.match(r"^\s*(\w+):\s*(.*)$", line)
        if m:
            rows.append((m.group(1), [float(x) for x in re.findall(NUMBER, m.group(2))]))
    return rows


# Not graded: the script runs the course's command line, which imports every student file
# (trajectories.py too); the graded tests below check the same numbers through the API.
@pytest.mark.parametrize("script, reference", [
    pytest.param("2d.py", REFERENCE_2D, marks=pytest.mark.uses("A1"), id="2d"),
    pytest.param("quadrotor.py", REFERENCE_3D, marks=pytest.mark.uses("B1"), id="3d")])
def test_question_1_prints_the_reference(run, script, reference):
    proc = run(script, "1")
    assert proc.returncode == 0, proc.stderr
    got, want = parse(proc.stdout), parse(reference)
    assert [label for label, _ in got] == [label for label, _ in want]
    for (label, g), (_, w) in zip(got, want):
        assert len(g) == len(w), label
        # printed to 8 significant digits: compare to the printing precision
        np.testing.assert_allclose(g, w, rtol=1e-6, atol=1e-12, err_msg=label)
    separators = [line for line in proc.stdout.splitlines() if line and set(line) == {"*"}]
    assert len(separators) == 3                    # as the starter code: asterisks before each block
    assert separators == ["*" * 24] * 3


def printout_from_the_api(vehicle, u, labels):
    """Question 1 through the API, one Sequence: noise off, 21 steps of the constant input
    u; the values after steps 0, 10 and 20 as ``[(label, value)]`` in the printout's order."""
    from feedback import run_sequence
    from sequence import Sequence
    seq, refs = Sequence(vehicle), []
    seq.put(sigma_t=0.0, sigma_r=0.0)
    for i in range(21):
        seq.mark(f"step {i} (t = {0.01 * i:.2f} s)")
        seq.call("dynamics", np.array(u))
        if i % 10 == 0:
            refs += [(label, seq.get(name)) for label, name in labels]
    results = run_sequence(seq, f" with the constant input u = {list(u)}, noise off")
    return [(label, results[ref.index]) for label, ref in refs]


@pytest.mark.parametrize("make, u, labels, reference", [
    pytest.param("Quadrotor_2D", [0.019 * 9.81, 0.023 * 9.81],
                 (("pos", "p"), ("vel", "v"), ("theta", "theta"), ("omega", "omega")),
                 REFERENCE_2D, marks=pytest.mark.A1(weight=0.25), id="2d"),
    pytest.param("Quadrotor", [0.006 * 9.81, 0.008 * 9.81, 0.010 * 9.81, 0.012 * 9.81],
                 (("pos", "p"), ("vel", "v"), ("quaternion", "q"), ("omega", "omega")),
                 REFERENCE_3D, marks=pytest.mark.B1(weight=0.5), id="3d")])
def test_printout_from_the_api_matches_the_sheet(make, u, labels, reference):
    """The printout's numbers from the Python API (SPEC section 2): after steps 0, 10, 20."""
    import aerial_mobility
    from feedback import check_call
    got = printout_from_the_api(getattr(aerial_mobility, make)(seed=1), u, labels)
    want = parse(reference)
    for n, ((label, value), (_, expected)) in enumerate(zip(got, want)):
        step = 10 * (n // 4)
        check_call(f"{make}.dynamics", dict(u=u, noise="off", steps=step + 1),
                   [(f"{label} after step {step}", value,
                     expected[0] if len(expected) == 1 else expected)],
                   rtol=1e-6, atol=1e-8)         # the sheet prints 8 decimals in an array


@pytest.mark.A1(weight=0.25)
def test_printout_from_the_api_matches_to_full_precision():
    """The same state from the Python API, compared with the sheet's full-precision values."""
    from aerial_mobility import Quadrotor_2D
    from feedback import check_call
    got = dict(printout_from_the_api(Quadrotor_2D(seed=1), [0.019 * 9.81, 0.023 * 9.81],
                                     (("theta", "theta"), ("omega", "omega"), ("t", "t"),
                                      ("step", "step")))[-4:])
    check_call("Quadrotor_2D.dynamics", dict(u=[0.019 * 9.81, 0.023 * 9.81], noise="off",
                                             steps=21),
               [("theta after 21 steps", got["theta"], 0.31243824161106704),
                ("omega after 21 steps", got["omega"], 3.1243824161106697),
                ("step (steps counted)", got["step"], 21), ("t", got["t"], 0.21)],
               rtol=1e-12, atol=0.0)
