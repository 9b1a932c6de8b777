"""The grid world as a Gymnasium environment: the core's world, the learner's percepts only.

``GridWorldEnv`` wraps ``core.world.GridWorld``; every rule (moves, doors, buttons, rewards, the
step cap, the indicator layout) is the core's, called, not copied. What the environment adds is
the Gymnasium surface:

- the observation is a ``Dict`` of the percepts a learner of this project may use: ``position``
  (x, y), ``indicators`` (the current cell's indicator bits, 1 = that indicator's door is
  closed), ``bumped`` (the last move was blocked) and ``watched`` (the reading of the indicator
  the learner asked to keep in view, -1 if none, see ``set_watch``). The reward is the core's;
  ``terminated`` means the goal was reached and ``truncated`` that the core's step cap ended
  the episode (the core bootstraps from a capped step, Gymnasium's meaning of truncation);
- ``reset(options=...)`` sets the episode's doors and buttons as the teacher's command does:
  ``closed_doors`` (door digits, e.g. ``[1, 3]``) or ``p_closed`` (each door closed with that
  probability, the curriculum's ``random`` stage), and ``buttons_live``. Without options an
  episode is the ``random`` stage with live buttons: the task itself, what the flat learners get;
- ``reset(seed=S)`` starts a trial: the indicator layout is trial ``trial``'s layout stream of
  seed ``S`` (``core.seeding.TrialStreams``), exactly as in ``prospective-experiment`` and the
  simulator node, and the random door configurations come from the trial's door stream, which
  is also ``env.np_random``;
- ``render()`` draws the world for people (``ansi`` text or an ``rgb_array`` image). It shows
  door states, which no observation holds: a learner that reads it is not percept-only.

Hidden by design (the paper's point, SPEC section 2): door states, which door each indicator bit
shows, where doors and buttons are, which button opens which door. They live in the core's
``HiddenState`` (``env.unwrapped.world.hidden_state()``), which a percept-only learner never
reads. This module imports neither rclpy nor anything of the nodes.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import gymnasium
from gymnasium import spaces
import numpy as np

from ..core import paths
from ..core.config import LearningConfig, load_learning_config, WorldConfig
from ..core.gridmap import door_mask, GridMap, load_map, N_ACTIONS
from ..core.seeding import random_door_mask, TrialStreams
from ..core.world import draw_indicators, GridWorld, Percept, Watch

ENV_ID = 'prospective_repair/GridWorld-v0'
RESET_OPTIONS = ('closed_doors', 'p_closed', 'buttons_live')
CELL_PIXELS = 16

# rgb_array colours (0-255): the same meaning as the simulator's markers.
_WALL, _FLOOR = (64, 64, 64), (250, 250, 250)
_DOOR_CLOSED, _DOOR_OPEN = (204, 26, 26), (26, 204, 26)
_BUTTON_LIVE, _BUTTON_INERT = (230, 179, 26), (128, 128, 128)
_START, _GOAL, _ROBOT = (51, 102, 255), (255, 204, 0), (26, 77, 255)


class GridWorldEnv(gymnasium.Env):
    """One trial's grid world. ``gymnasium.make('prospective_repair/GridWorld-v0', map=PATH)``.

    Arguments (all keywords): ``map`` (a map file, or a parsed ``GridMap``; default the paper
    map), ``learning_config`` (a ``config/learning.yaml``-style file: rewards, step cap,
    indicator bits per cell; default the shipped one), ``step_cap`` (overrides that file's
    episode cap), ``trial`` (which trial's streams a seed stands for, default 0), ``render_mode``
    (``'ansi'``, ``'rgb_array'`` or None).
    """

    metadata = {'render_modes': ['ansi', 'rgb_array'], 'render_fps': 10}

    def __init__(self, map: str | Path | GridMap | None = None,  # noqa: A002 - make()'s name
                 learning_config: str | Path | None = None, step_cap: int | None = None,
                 trial: int = 0, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata['render_modes']:
            raise ValueError(f'render_mode {render_mode!r} is not one of '
                             f'{", ".join(self.metadata["render_modes"])} (or None)')
        if isinstance(trial, bool) or not isinstance(trial, (int, np.integer)) or trial < 0:
            raise ValueError(f'trial must be an integer >= 0, not {trial!r}')
        self.gmap = map if isinstance(map, GridMap) else load_map(map or paths.default_map())
        cfg: LearningConfig = load_learning_config(learning_config
                                                   or paths.default_learning_config())
        world = cfg.world
        if step_cap is not None:
            if isinstance(step_cap, bool) or not isinstance(step_cap, (int, np.integer)) \
                    or not 1 <= step_cap < 2**31:
                raise ValueError(f'step_cap must be an integer in [1, 2^31), not {step_cap!r}')
            world = WorldConfig(step_cap=int(step_cap), step_reward=world.step_reward,
                                goal_reward=world.goal_reward,
                                indicators_per_cell=world.indicators_per_cell)
        self.world_cfg = world
        self.trial = int(trial)
        self.render_mode = render_mode
        g = self.gmap
        self.n_indicators = min(world.indicators_per_cell, g.n_doors)
        indicators = (spaces.MultiBinary(self.n_indicators) if self.n_indicators
                      else spaces.Box(0, 1, (0,), np.int8))
        self.observation_space = spaces.Dict({
            'position': spaces.MultiDiscrete([g.width, g.height]),
            'indicators': indicators,
            'bumped': spaces.Discrete(2),
            'watched': spaces.Discrete(3, start=-1),
        })
        self.action_space = spaces.Discrete(N_ACTIONS)  # core.gridmap.Action: up, down, l, r
        self.world: GridWorld | None = None  # built at the first reset (it needs the seed)
        self.watch: Watch | None = None
        self._percept: Percept | None = None
        self._ret = 0.0

    # -- the Gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: Mapping[str, Any] | None = None) -> tuple[dict, dict]:
        closed, p_closed, live = self._parse_options(options)  # before anything changes
        super().reset(seed=seed)
        if seed is not None or self.world is None:
            # A new trial: the core's streams of (seed, trial). Without a seed, Gymnasium's
            # own entropy-drawn seed (np_random_seed) stands for it, so the run can be redone.
            streams = TrialStreams.make(self.np_random_seed, self.trial)
            layout = draw_indicators(self.gmap, streams.layout,
                                     self.world_cfg.indicators_per_cell)
            self.world = GridWorld(self.gmap, layout, self.world_cfg)
            self._np_random = streams.doors  # the env's randomness: the random doors
        if closed is None:
            closed = random_door_mask(self.np_random, self.gmap.n_doors, p_closed)
        self.watch = None
        self._ret = 0.0
        self._percept = self.world.reset(closed, live)
        return self._observation(self._percept), self._info(self._percept)

    def step(self, action: int | np.integer) -> tuple[dict, float, bool, bool, dict]:
        if self.world is None:
            raise RuntimeError('step() before reset(): call reset() first')
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)) \
                or not self.action_space.contains(int(action)):
            raise ValueError(f'action {action!r} is not one of 0..{N_ACTIONS - 1} (up, down, '
                             'left, right)')
        p = self._percept = self.world.step(int(action), self.watch)
        self._ret += p.reward
        truncated = p.episode_end and not p.reached_goal
        return (self._observation(p), float(p.reward), bool(p.reached_goal), bool(truncated),
                self._info(p))

    def render(self) -> str | np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn('render() without a render_mode: make the environment with '
                                  "render_mode='ansi' or 'rgb_array'")
            return None
        if self.world is None:
            raise RuntimeError('render() before reset(): call reset() first')
        return self._ansi() if self.render_mode == 'ansi' else self._rgb()

    def close(self) -> None:
        self.world = None

    # -- the watched indicator (SPEC P1) ------------------------------------------------------
    def set_watch(self, x: int | None, y: int | None = None, bit: int | None = None) -> None:
        """Keep indicator ``bit`` of cell (x, y) in view: from the next step on, ``watched``
        reads it (what the prospective learner does while a contingency runs); ``set_watch(
        None)`` stops. It reveals a bit the robot can see in that cell, never a door. The watch
        ends at each reset."""
        if x is None:
            self.watch = None
            return
        g = self.gmap
        for name, v, hi in (('x', x, g.width), ('y', y, g.height), ('bit', bit,
                                                                    self.n_indicators)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v < hi:
                raise ValueError(f'watch {name} {v!r} is outside 0..{hi - 1} (the '
                                 f'{g.width} x {g.height} map, {self.n_indicators} '
                                 'indicator bits per cell)')
        self.watch = Watch(int(x), int(y), int(bit))

    # -- helpers ------------------------------------------------------------------------------
    def _parse_options(self, options: Mapping[str, Any] | None
                       ) -> tuple[int | None, float, bool]:
        """(closed door mask or None for a random draw, p_closed, buttons_live); ValueError
        naming the option for anything malformed."""
        if options is None:
            options = {}
        if not isinstance(options, Mapping):
            raise ValueError(f'reset options must be a dict, not {type(options).__name__}')
        unknown = sorted(str(k) for k in options if k not in RESET_OPTIONS)
        if unknown:
            raise ValueError(f'unknown reset option {unknown[0]!r} (known: '
                             f'{", ".join(RESET_OPTIONS)})')
        live = options.get('buttons_live', True)
        if not isinstance(live, (bool, np.bool_)):
            raise ValueError(f'reset option buttons_live must be true or false, not {live!r}')
        if 'closed_doors' in options and 'p_closed' in options:
            raise ValueError('reset options closed_doors and p_closed exclude each other')
        p_closed = options.get('p_closed', 0.5)
        if isinstance(p_closed, bool) or not isinstance(p_closed, (int, float, np.floating)) \
                or not 0.0 <= p_closed <= 1.0:
            raise ValueError(f'reset option p_closed must be a number in [0, 1], not '
                             f'{p_closed!r}')
        closed = None
        if 'closed_doors' in options:
            closed = self._door_mask(options['closed_doors'])
        return closed, float(p_closed), bool(live)

    def _door_mask(self, doors: Any) -> int:
        labels = self.gmap.door_labels
        if isinstance(doors, (str, bytes)) or not isinstance(doors, Iterable):
            raise ValueError(f'reset option closed_doors must be a list of door digits, not '
                             f'{doors!r}')
        try:
            return door_mask(labels, doors)
        except ValueError as exc:
            raise ValueError(f'reset option closed_doors: {exc}') from None

    def _observation(self, p: Percept) -> dict:
        return {'position': np.array((p.x, p.y), dtype=np.int64),
                'indicators': np.array(p.indicators, dtype=np.int8),
                'bumped': int(p.bumped), 'watched': int(p.watched)}

    @staticmethod
    def _info(p: Percept) -> dict:
        return {'episode': p.episode, 'step': p.step}

    def _ansi(self) -> str:
        h = self.world.hidden_state()
        p = self._percept
        return (self.gmap.render_ascii(robot=h.cell, closed_mask=h.closed_mask)
                + f'\nepisode {p.episode} step {p.step} return {self._ret:.2f} '
                f'(R robot, _ open door, buttons {"live" if h.buttons_live else "inert"})\n')

    def _rgb(self) -> np.ndarray:
        g, h = self.gmap, self.world.hidden_state()
        img = np.empty((g.height, g.width, 3), dtype=np.uint8)
        img[:] = _FLOOR
        img[~g.passable.reshape(g.height, g.width)] = _WALL
        for k, cell in enumerate(g.door_cells):
            x, y = g.xy(cell)
            img[y, x] = _DOOR_CLOSED if (h.closed_mask >> k) & 1 else _DOOR_OPEN
        for cell in g.button_cells:
            x, y = g.xy(cell)
            img[y, x] = _BUTTON_LIVE if h.buttons_live else _BUTTON_INERT
        for cell, colour in ((g.start, _START), (g.goal, _GOAL)):
            x, y = g.xy(cell)
            img[y, x] = colour
        big = np.repeat(np.repeat(img, CELL_PIXELS, axis=0), CELL_PIXELS, axis=1)
        x, y = g.xy(h.cell)  # the robot: a disc in its cell
        r = np.arange(CELL_PIXELS) - (CELL_PIXELS - 1) / 2
        disc = (r[:, None] ** 2 + r[None, :] ** 2) <= (0.35 * CELL_PIXELS) ** 2
        big[y * CELL_PIXELS:(y + 1) * CELL_PIXELS, x * CELL_PIXELS:(x + 1) * CELL_PIXELS][disc] \
            = _ROBOT
        return big


__all__ = ['ENV_ID', 'GridWorldEnv']
