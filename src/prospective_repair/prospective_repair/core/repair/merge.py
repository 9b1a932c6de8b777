"""Step 9: choose pi_g's trigger among the measured candidates, and merge pi_g into the failing
policy as a contingency that fires wherever its percept rejects, from that trigger onward along
the policy (SPEC P9). The learner then loops back to step 3 (``learner.ProspectiveLearner``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..config import RepairConfig
from .schema import common_path

if TYPE_CHECKING:
    from .classifier import Candidate
    from .compensatory import TriggerSearch
    from .schema import Contingency


def choose_trigger(candidates: list[Candidate], rc: RepairConfig) -> int | None:
    """The index of the trigger to keep: the cheapest measured one, or a later one along the
    failing policy that costs hardly more; None if no candidate ever restored the percept."""
    last = rc.measure_last
    scored = [(c.measured(last), i) for i, c in enumerate(candidates)
              if c.measured(last) is not None and not c.foreign]
    if not scored:
        return None
    # A compensatory path that starts later crosses less of the world (fewer doors that may be
    # shut on it), so the scope widens only when that pays.
    cheapest = min(m for m, _ in scored)
    near = [i for m, i in scored if m <= cheapest * (1 + rc.trigger_slack)]
    return max(near, key=lambda i: (np.mean(candidates[i].fire_steps[-last:]),
                                    candidates[i].order))


def set_trigger(c: Contingency, search: TriggerSearch, best: int, rc: RepairConfig) -> None:
    """Give contingency ``c`` the searched candidate ``best`` as its trigger: its zone, the
    percept that arms it there, and what its greedy runs measured from it (the cost, where it
    took over, pi_g's length, which seeds pi_g's budget)."""
    last = rc.measure_last
    c.zone = search.zones[best]
    chosen = search.candidates[best]
    c.trigger = (chosen.x, chosen.y, chosen.bit)
    c.features[chosen.y * search.width + chosen.x] = chosen.bit  # the trigger arms it
    c.measured_steps = chosen.measured(last)
    c.fire_step = float(np.mean(chosen.fire_steps[-last:]))
    c.measured_length = (float(np.mean(chosen.lengths[-last:])) if chosen.lengths
                         else c.measured_steps - c.fire_step)
    c.policy.baseline.extend(chosen.lengths[-last:])
    c.policy.designed = c.measured_length


def merge_contingency(c: Contingency, search: TriggerSearch, best: int,
                      rc: RepairConfig) -> None:
    """Make the searched pi_g ``c`` a contingency triggered from candidate ``best``: its zone,
    its trigger, what it measured, and its own context as a policy of the schema."""
    set_trigger(c, search, best, rc)
    c.restore_cell = search.record.restore_cell
    # pi_g's own context: its restores during the repair are its reference successes, and the
    # cells most of those runs passed are its path.
    runs = [t for t in search.activations if t.success]
    c.policy.snapshot.extend(runs)
    c.policy.path = common_path(runs)
    for trace in runs:
        c.policy.passed(trace)
