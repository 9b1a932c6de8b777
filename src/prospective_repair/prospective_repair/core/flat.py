"""The flat learners of SPEC section 4, on the ``random`` stage only.

- ``flat-paper``: epsilon-greedy Q-learning on (x, y, 3 indicator bits);
- ``flat-full``: the same on (x, y, all door bits), the paper's "full state description".

``run_flat_trial`` is the fast path (compiled kernel); ``run_flat_reference`` is the same learner
stepped through ``GridWorld`` and ``QLearner`` in plain Python, used by the parity test.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .config import LearningConfig
from .gridmap import GridMap
from .kernel import KernelWorld, run_episodes
from .qlearning import QLearner, init_q
from .rules import pack_bits
from .seeding import TrialStreams, random_door_masks
from .world import GridWorld, Percept, draw_indicators

FLAT_ENCODING = {'flat-paper': 'indicators', 'flat-full': 'doors'}
CHUNK_EPISODES = 500


def evaluate_q(kw: KernelWorld, q: np.ndarray, n_doors: int, cfg: LearningConfig,
               rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Run the learned Q-table without learning from the start in every door configuration:
    once greedily and ``episodes_per_config`` times epsilon-greedily."""
    masks = np.arange(1 << n_doors, dtype=np.int64)
    _, g_steps, g_ok = run_episodes(kw, q, rng, masks, True, cfg.world, cfg.q_learning,
                                    epsilon=0.0, learn=False)
    reps = cfg.evaluation.episodes_per_config
    _, e_steps, e_ok = run_episodes(kw, q, rng, np.repeat(masks, reps), True, cfg.world,
                                    cfg.q_learning, epsilon=cfg.evaluation.epsilon, learn=False)
    return {'greedy_steps': g_steps, 'greedy_success': g_ok,
            'epsilon_steps': e_steps.reshape(-1, reps), 'epsilon_success': e_ok.reshape(-1, reps)}


def run_flat_trial(method: str, gmap: GridMap, cfg: LearningConfig, seed: int, trial: int,
                   episodes: int, progress: Callable[[int], None] | None = None) -> dict:
    """One trial of a flat learner with the compiled kernel."""
    streams = TrialStreams.make(seed, trial)
    indicators = draw_indicators(gmap, streams.layout, cfg.world.indicators_per_cell)
    kw = KernelWorld.build(gmap, indicators, FLAT_ENCODING[method])
    q = init_q(kw.n_states, cfg.q_learning, streams.agent)
    masks = random_door_masks(streams.doors, episodes, gmap.n_doors)
    parts = []
    for lo in range(0, episodes, CHUNK_EPISODES):
        parts.append(run_episodes(kw, q, streams.agent, masks[lo:lo + CHUNK_EPISODES], True,
                                  cfg.world, cfg.q_learning))
        if progress is not None:
            progress(len(parts[-1][0]))
    reward, steps, success = (np.concatenate(p) for p in zip(*parts)) if parts else (
        np.empty(0), np.empty(0, np.int32), np.empty(0, bool))
    result = {'reward': reward, 'steps': steps, 'success': success,
              'mask': masks.astype(np.int32), 'buttons_live': np.ones(episodes, dtype=bool)}
    result.update(evaluate_q(kw, q, gmap.n_doors, cfg, streams.evaluation))
    return result


def run_flat_reference(method: str, gmap: GridMap, cfg: LearningConfig, seed: int, trial: int,
                       episodes: int) -> dict:
    """The same trial in plain Python, one ``GridWorld.step`` at a time (the parity reference).

    ``flat-full`` is given the door bits a priori (that is what the baseline is); it reads them
    from
    the world's hidden state, which no other learner does.
    """
    streams = TrialStreams.make(seed, trial)
    indicators = draw_indicators(gmap, streams.layout, cfg.world.indicators_per_cell)
    world = GridWorld(gmap, indicators, cfg.world)
    n_ind = world.n_indicators
    if method == 'flat-paper':
        stride = 1 << n_ind

        def state(p: Percept) -> int:
            return gmap.cell(p.x, p.y) * stride + pack_bits(p.indicators)
    else:
        stride = 1 << gmap.n_doors

        def state(p: Percept) -> int:
            return gmap.cell(p.x, p.y) * stride + world.hidden_state().closed_mask
    agent = QLearner(gmap.n_cells * stride, cfg.q_learning, streams.agent)
    masks = random_door_masks(streams.doors, episodes, gmap.n_doors)
    reward = np.empty(episodes)
    steps = np.empty(episodes, dtype=np.int32)
    success = np.empty(episodes, dtype=bool)
    for e in range(episodes):
        p = world.reset(int(masks[e]), buttons_live=True)
        s, ret = state(p), 0.0
        while not p.episode_end:
            a = agent.act(s)
            p = world.step(a)
            s2 = state(p)
            agent.learn(s, a, p.reward, s2, p.reached_goal)
            ret += p.reward
            s = s2
        reward[e], steps[e], success[e] = ret, p.step, p.reached_goal
    return {'reward': reward, 'steps': steps, 'success': success, 'q': agent.q}
