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
