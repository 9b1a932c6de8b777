"""``core/oracle.py``: the exploring optimum (``exploring_optimal_steps``), the expected steps of
an epsilon-greedy walk along the optimal path."""

from __future__ import annotations

import numpy as np
import pytest

from prospective_repair.core.gridmap import parse_map
from prospective_repair.core.oracle import exploring_optimal_steps, optimal_steps


# --- the common convergence measure ------------------------------------------------------------

CORRIDOR = '#######\n#S...G#\n#######\n'


def test_exploring_optimum_without_exploration_is_the_optimum(paper_map):
    np.testing.assert_allclose(exploring_optimal_steps(paper_map, 0.0), optimal_steps(paper_map))


def corridor_walk(epsilon: float) -> float:
    """The expected steps from x = 1 to the goal at x = 5 of the corridor, written out: at the
    start, right moves (optimal) and the other three actions bump; inside, up and down bump."""
    right = 1 - epsilon + epsilon / 4
    a = np.zeros((4, 4))
    b = np.ones(4)
    for i in range(4):  # unknowns E1..E4 (E5 = 0 at the goal)
        a[i, i] = 1.0
        if i == 0:
            a[0, 0] -= 1 - right
        else:
            a[i, i] -= epsilon / 2
            a[i, i - 1] -= epsilon / 4
        if i < 3:
            a[i, i + 1] -= right
    return float(np.linalg.solve(a, b)[0])


@pytest.mark.parametrize('epsilon', [1.0, 0.5, 0.1])
def test_exploring_optimum_of_a_corridor(epsilon):
    """Four cells to the goal, walls bouncing the robot back: the policy evaluation equals the
    same expectation written out by hand."""
    gmap = parse_map(CORRIDOR, 'corridor.txt')
    assert exploring_optimal_steps(gmap, epsilon)[0] == pytest.approx(corridor_walk(epsilon))
    assert 4 < corridor_walk(0.1) < 5


# --- answers kept per map ------------------------------------------------------------------------

TWO_DOORS = '#######\n#a#b###\n#.#.###\n#S1.2G#\n#######\n'  # b lies behind door 1


def test_a_kept_answer_is_the_maps_own_and_callers_get_copies():
    gmap = parse_map(TWO_DOORS, 'two')
    first = optimal_steps(gmap)
    first[:] = -7  # a caller that writes into its answer changes no later one
    again = optimal_steps(gmap)
    assert again.tolist() != first.tolist()
    assert again.flags.writeable
    # another map object with the same rows asks the same question; other rows another one
    np.testing.assert_array_equal(optimal_steps(parse_map(TWO_DOORS, 'copy')), again)
    assert again.tolist() == [4, 8, 8, 12]
    moved = TWO_DOORS.replace('#a#b###', '#b#a###')  # a behind its own door: no way there
    assert optimal_steps(parse_map(moved, 'moved')).tolist() == [4, -1, 8, -1]


def test_all_buttons_live_is_not_door_1s_button_alone():
    gmap = parse_map(TWO_DOORS, 'two')
    every = optimal_steps(gmap, buttons_live=True)  # every button: the mask 3, not 1
    door_1_only = optimal_steps(gmap, buttons_live=1)
    assert every[3] >= 0 and door_1_only[3] == -1  # both doors shut: door 2's button is needed
    np.testing.assert_array_equal(optimal_steps(gmap, buttons_live=3), every)
    np.testing.assert_array_equal(exploring_optimal_steps(gmap, 0.0), every)
