"""Prospective repair: Algorithm 1 of Ou & Grupen, as a learner driven one step at a time.

The learner sees ``Percept`` objects only (SPEC section 2). Its schema is a tree of policies on
(x, y): the general policy pi at the root, and below any policy the contingencies merged into it,
each with its own compensatory policy pi_g, which may have contingencies of its own (a button
behind another door). Executing the tree is the hybrid policy pi'. The steps follow the paper's
Algorithm 1, applied to every policy of the tree in the same way:

1-2. Learn pi with Q-learning on (x, y) in the teacher's first, simple context.
3.   Execute pi' and judge every activation of every policy against what that policy cost in the
     context it was learned in (its own steps, exploration on). When a policy fails repeatedly
     (a failure *rate*, P11), its data set D holds, per activation, the auxiliary percepts
     (indicator bits first seen in each cell) and whether the activation succeeded.
4.   Fit a C4.5-style tree (scikit-learn, entropy criterion) on D; its root split is the percept
     g: an indicator (cell, bit) and the value for which g accepts (predicts success). The split
     must be significant (a one-sided Fisher test over the features that vary).
5.   The subgoal MDP <S, A, R'>: same states and actions, R' paid when the watched indicator is
     restored to the value g accepts (SPEC P1).
6-8. For the states where g rejects (the candidate triggers: the cells along the failing policy
     whose indicator reads like g's), learn one compensatory policy pi_g, starting from one
     candidate at a time. The search widens from the failure backwards until the first restore
     shows where the percept is restored, then measures the candidates in the order of a lower
     bound on their cost (their place along the policy plus the grid distance to that cell),
     until no unmeasured one can beat the best measured (SPEC P2, P14).
9.   Merge pi_g into the failing policy as a contingency that fires wherever its percept rejects,
     from the chosen trigger onward along that policy (SPEC P9). Loop back to 3: a contingency
     that fails repeatedly is repaired like pi (P13), and its own contingencies interrupt it.
     When percepts earlier along its parent turn out to predict a contingency's takeovers (D
     showed only what its failures showed), steps 6-8 run again from there: an earlier trigger
     if it is cheaper (``learner._search_earlier``).

Every decision is returned as plain data (``events``, ``repairs``) for nodes to publish and
tests to check. Once a policy is part of the schema it only learns what raises its values along
its own path (SPEC P3, P10).

Where each part lives, in the order a reader meets it:

- ``schema``: what the algorithm builds: pi and each pi_g (``Policy``, with what step 3 judges
  it by), activations (``EpisodeTrace``), contingencies, repair records.
- ``learner``: ``ProspectiveLearner``, the loop of steps 1-9 in order.
- ``hybrid``: pi', the stack of running policies: arming, firing, restoring, handing back.
- ``classifier``: steps 3-4, the data set D (``DataSet``) and the percept g (``find_percept``),
  then the candidate triggers (``candidate_triggers``).
- ``compensatory``: steps 5-8, R' (``subgoal_reward``) and the search for pi_g's trigger
  (``TriggerSearch``).
- ``merge``: step 9, the trigger chosen (``choose_trigger``) and pi_g merged
  (``merge_contingency``).
- ``plain``: the plain steps of pi' handed to compiled code (``core/executor.py``, the
  learner lane).

The names below are this package's interface; they also keep the module path that checkpoints
written before the split pickled (``core.repair.Policy``, ``core.repair._RepairState``, ...).
"""

from .classifier import (association, Candidate, candidate_triggers, DataSet,
                         earlier_triggers, find_percept, fit_classifier, TreeResult)
from .compensatory import percept_restored, subgoal_reward, TriggerSearch
from .hybrid import _EpisodeState, _Frame, Decision, HybridPolicy  # noqa: F401 (old paths)
from .learner import ProspectiveLearner
from .merge import choose_trigger, merge_contingency
from .plain import (C_AFTER, C_RESTORE, EVENTS, F_ALPHA, F_BUDGET, F_EPSILON, F_GAMMA, F_LIMIT,
                    I_A, I_ACTING_G, I_ARMED_REPAIR, I_AVOID, I_CHECK_BUDGET, I_ENDED, I_EPOCH,
                    I_HELD_REJECT, I_HELD_REJECTING, I_LEARN, I_LIMITED, I_MON_REJECT, I_N, I_NE,
                    I_NV, I_OWN, I_REPAIR, I_S, I_SEG, I_TOP_REJECT, I_WANTS, I_WATCH, N_FSLOTS,
                    N_SLOTS, PLAIN_LOG, PlainRun, PlainRuns, watch_code)
from .schema import (ACQUIRE, common_path, Contingency, EpisodeTrace, EXECUTE, PI, Policy, REPAIR,
                     RepairRecord)

_RepairState = TriggerSearch  # its name before the split (old checkpoints, tests)

__all__ = [
    'ACQUIRE', 'association', 'C_AFTER', 'C_RESTORE', 'Candidate', 'candidate_triggers',
    'choose_trigger',
    'common_path', 'Contingency', 'DataSet', 'Decision', 'earlier_triggers', 'EpisodeTrace',
    'EVENTS', 'EXECUTE',
    'F_ALPHA', 'F_BUDGET', 'F_EPSILON', 'F_GAMMA', 'F_LIMIT', 'find_percept', 'fit_classifier',
    'HybridPolicy', 'I_A', 'I_ACTING_G', 'I_ARMED_REPAIR', 'I_AVOID', 'I_CHECK_BUDGET', 'I_ENDED',
    'I_EPOCH',
    'I_HELD_REJECT',
    'I_HELD_REJECTING', 'I_LEARN', 'I_LIMITED', 'I_MON_REJECT', 'I_N', 'I_NE', 'I_NV', 'I_OWN',
    'I_REPAIR', 'I_S', 'I_SEG', 'I_TOP_REJECT', 'I_WANTS', 'I_WATCH',
    'merge_contingency', 'N_FSLOTS', 'N_SLOTS', 'percept_restored',
    'PI', 'PLAIN_LOG', 'PlainRun', 'PlainRuns', 'Policy', 'ProspectiveLearner',
    'REPAIR', 'RepairRecord', 'subgoal_reward', 'TreeResult', 'TriggerSearch', 'watch_code',
]
