"""The public tests' tabulated reference values are what the instructor's solution computes
now (tests/data/*.npz, made by ``python -m aerial_mobility.instructor.make_public_data``):
the data come from the reference, never from the code under test."""
import numpy as np
import pytest

from aerial_mobility.instructor import make_public_data as mpd


@pytest.mark.parametrize("problem", list(mpd.TABLES))
def test_tabulated_values_equal_the_solution(problem):
    fresh = mpd.TABLES[problem]()
    assert mpd.differences(problem, fresh) == [], (
        f"tests/data for {problem} is stale: run python -m aerial_mobility.instructor.make_public_data")
    with np.load(mpd.path(problem), allow_pickle=False) as saved:    # plain arrays, no pickles
        assert all(saved[name].dtype == float for name in saved.files)


def test_the_stubs_list_matches_the_solution_blocks():
    assert mpd.STUBS.read_text() == mpd.stubs_text()
