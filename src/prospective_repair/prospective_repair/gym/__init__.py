"""Gymnasium: ``import prospective_repair.gym`` registers ``prospective_repair/GridWorld-v0``.

    import gymnasium
    import prospective_repair.gym  # noqa: F401 - registers the environment
    env = gymnasium.make('prospective_repair/GridWorld-v0', map='config/maps/paper_30x30.txt')
    obs, info = env.reset(seed=0)                       # trial 0's indicator layout of seed 0
    obs, info = env.reset(options={'closed_doors': [1], 'buttons_live': True})

The environment is ``env.GridWorldEnv`` (the core's world, the learner's percepts only); the
README's *Gymnasium* section says what it shows and what it hides. No episode limit is added
on top of the core's own step cap (``truncated`` when it is hit).
"""

from __future__ import annotations

import gymnasium

from .env import ENV_ID, GridWorldEnv

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point='prospective_repair.gym.env:GridWorldEnv',
                       disable_env_checker=False)

__all__ = ['ENV_ID', 'GridWorldEnv']
