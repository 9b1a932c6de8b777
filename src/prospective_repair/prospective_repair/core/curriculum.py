"""The teacher's curriculum (SPEC section 3) and its advancement rule, shared by the batch runner
and the teacher node.

A curriculum is a list of stages; each fixes how an episode's doors start and whether buttons
work. A curriculum file may list its stages or say ``stages: from_map``: then the teacher derives
them from the map (``derive_stages``): the first context, one stage per door in teaching order,
then the random stage. The teacher advances when the learner's performance in the stage has
settled (the last window's success rate is high, its mean steps no longer improve on the window
before, and their spread is small), when the stage's episode cap is hit, or, with
``advance.budget_share``, when a stage that waits for no learner event has run that many times
its share of the run's budget left. The last stage runs until the experiment's episode budget is
spent.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import ConfigError, check_value, load_yaml
from .gridmap import GridMap
from .oracle import optimal_steps
from .seeding import random_door_mask


@dataclass(frozen=True)
class Stage:
    """One context the teacher sets up."""

    name: str
    closed: tuple[int, ...] = ()  # door indices closed at every episode start
    p_closed: float | None = None  # if set: each door closed with this probability instead
    buttons_live: bool = True
    min_episodes: int = 50
    max_episodes: int = 1000
    require_event: str | None = None  # a learner event needed before the stage may settle


@dataclass(frozen=True)
class AdvanceRule:
    """When a stage has settled."""

    window: int = 50  # episodes per comparison window
    success_rate: float = 0.95  # required success rate in the last window
    max_improvement: float = 0.05  # relative drop of mean steps, previous -> last window
    max_spread: float = 0.5  # std / mean of the last window's steps
    # A stage that waits for no learner event advances anyway once it has run this many times
    # its share of the episodes left (``share_cap``); None: only the stage's own cap.
    budget_share: float | None = None

    def settled(self, steps: np.ndarray, success: np.ndarray) -> bool:
        w = self.window
        if len(steps) < 2 * w:
            return False
        last, prev = steps[-w:], steps[-2 * w:-w]
        if success[-w:].mean() < self.success_rate or last.std() > self.max_spread * last.mean():
            return False
        return (prev.mean() - last.mean()) <= self.max_improvement * prev.mean()

    def share_cap(self, budget: int, start: int, stages_left: int) -> float:
        """The most episodes a stage that began at episode ``start`` may run under
        ``budget_share``: that many times the episodes left then over the stages left (itself
        and the last included), so that one stage that never settles cannot spend the budget of
        the doors after it."""
        if self.budget_share is None:
            return math.inf
        return self.budget_share * max(0, budget - start) / stages_left


@dataclass(frozen=True)
class Curriculum:
    name: str
    stages: tuple[Stage, ...]
    rule: AdvanceRule
    episodes: int  # the whole run's episode budget (the last stage fills it)
    source: str = ''

    def total_episode_cap(self) -> int:
        return self.episodes


@dataclass
class Teacher:
    """Decides each episode's start configuration and when to advance; same code in batch and
    in the teacher node. ``doors_rng`` is the trial's door stream (random stages only)."""

    curriculum: Curriculum
    n_doors: int
    doors_rng: np.random.Generator
    stage_index: int = 0
    stage_starts: list[int] = field(default_factory=lambda: [0])
    _steps: list[int] = field(default_factory=list)
    _success: list[bool] = field(default_factory=list)
    _required_seen: bool = False
    episodes: int = 0
    advanced_by: str = ''  # why the last stage ended: 'settled', 'its cap' or its share
    budget: int | None = None  # the run's episodes (``budget_share``); None: the curriculum's

    @property
    def stage(self) -> Stage:
        return self.curriculum.stages[self.stage_index]

    @property
    def finished(self) -> bool:
        """True once the last stage has been reached."""
        return self.stage_index == len(self.curriculum.stages) - 1

    def episode_config(self) -> tuple[int, bool]:
        """(closed door mask, buttons live) for the next episode."""
        st = self.stage
        if st.p_closed is not None:
            return random_door_mask(self.doors_rng, self.n_doors, st.p_closed), st.buttons_live
        mask = 0
        for k in st.closed:
            mask |= 1 << k
        return mask, st.buttons_live

    def record(self, steps: int, success: bool, events: Iterable[str] = ()) -> bool:
        """Record an episode's outcome and the learner events it raised; returns True if the
        teacher advanced to a new stage."""
        self.episodes += 1
        self._steps.append(steps)
        self._success.append(success)
        st = self.stage
        if st.require_event is not None and st.require_event in events:
            self._required_seen = True
        n = len(self._steps)
        if self.finished or n < st.min_episodes:
            return False
        ready = st.require_event is None or self._required_seen
        rule = self.curriculum.rule
        budget = self.curriculum.episodes if self.budget is None else self.budget
        share = math.inf if st.require_event is not None else rule.share_cap(
            budget, self.stage_starts[-1], len(self.curriculum.stages) - self.stage_index)
        if ready and rule.settled(np.asarray(self._steps), np.asarray(self._success)):
            self.advanced_by = 'settled'
        elif n >= st.max_episodes:
            self.advanced_by = 'its cap'
        elif n >= share:
            self.advanced_by = 'its share of the budget'
        else:
            return False
        self.stage_index += 1
        self.stage_starts.append(self.episodes)
        self._steps, self._success = [], []
        self._required_seen = False
        return True


@dataclass(frozen=True)
class DoorLesson:
    """Why the derived curriculum teaches a door where it does (``derive_stages``)."""

    door: str  # the door's digit
    context: tuple[str, ...]  # doors closed with it: the lesson's stage closes context + door
    depth: int | None  # 0: it cuts the all-open path; d: it matters once its context is closed
    extra_steps: int  # steps it adds in its context, its own button unused (-1: no way)


def door_lessons(gmap: GridMap, optimum: np.ndarray | None = None) -> list[DoorLesson]:
    """The teacher's view of the map (the teacher may know the map; the learner never does):
    for every door, the context in which closing it first costs the robot something.

    Depth 0 are the doors on the path: closed alone, they lengthen the shortest way to the goal
    that presses no button (a button on the way may make the optimum no longer, but the robot has
    to learn to press it), in the order the all-open path meets them. A door of depth d + 1
    guards the way to the buttons of a depth-d lesson's context: with that context closed, also
    closing it (and not using its own button) lengthens the optimum (a nested dependency); its
    lesson closes that context and the door. Doors that matter in none of these contexts (a
    dead-end room) come last, alone, with depth None.
    """
    opt = optimal_steps(gmap) if optimum is None else optimum
    walk = optimal_steps(gmap, buttons_live=False)
    every = (1 << gmap.n_doors) - 1
    without = {}  # door -> optimum with its own button out of use
    n = gmap.n_doors
    dist = _distances_from_start(gmap)
    lessons: list[DoorLesson] = []
    placed: set[int] = set()
    frontier = [0]  # context masks of the previous depth, in teaching order
    depth = 0
    while frontier:
        nxt = []
        for ctx in frontier:
            found = []
            for k in range(n):
                if k in placed or (ctx >> k) & 1:
                    continue
                mask = ctx | 1 << k
                if ctx == 0:
                    cost, base = walk[mask], walk[0]
                else:
                    if k not in without:
                        without[k] = optimal_steps(gmap, buttons_live=every & ~(1 << k))
                    cost, base = without[k][mask], opt[ctx]
                if base >= 0 and (cost < 0 or cost > base):
                    found.append((k, -1 if cost < 0 else int(cost - base)))
            found.sort(key=lambda f: (dist[gmap.door_cells[f[0]]], f[0]))
            for k, extra in found:
                placed.add(k)
                mask = ctx | 1 << k
                lessons.append(DoorLesson(gmap.door_labels[k], _labels(gmap, ctx), depth, extra))
                nxt.append(mask)
        frontier = nxt
        depth += 1
    for k in range(n):
        if k not in placed:
            lessons.append(DoorLesson(gmap.door_labels[k], (), None, 0))
    return lessons


def derive_stages(gmap: GridMap) -> list[dict]:
    """``stages: from_map``: the first context (all doors open, buttons inert, until the learner
    reports its general policy acquired), one stage per door as ``door_lessons`` orders them
    (``close_door_<k>``, or ``close_doors_<context>_<k>`` for a nested lesson), then the task
    itself, every door closed with probability 0.5."""
    stages = [{'name': 'all_open', 'closed': [], 'buttons_live': False,
               'require_event': 'general_policy_acquired'}]
    for lesson in door_lessons(gmap):
        doors = [*lesson.context, lesson.door]
        name = ('close_door_' if len(doors) == 1 else 'close_doors_') + '_'.join(doors)
        stages.append({'name': name, 'closed': doors})
    stages.append({'name': 'random', 'p_closed': 0.5})
    return stages


def auto_episodes(gmap: GridMap) -> int:
    """``episodes: auto``: the paper's 2,000 episodes for up to 6 doors, 300 more per door
    beyond (each door adds a stage and doubles the task's door configurations)."""
    return 2000 + 300 * max(0, gmap.n_doors - 6)


def _labels(gmap: GridMap, mask: int) -> tuple[str, ...]:
    return tuple(gmap.door_labels[k] for k in range(gmap.n_doors) if (mask >> k) & 1)


def _distances_from_start(gmap: GridMap) -> list[int]:
    """Steps from the start to every cell with every door open (-1: unreachable)."""
    dist = [-1] * gmap.n_cells
    dist[gmap.start] = 0
    queue = [gmap.start]
    for c in queue:
        for n in gmap.move[c].tolist():
            if dist[n] < 0:
                dist[n] = dist[c] + 1
                queue.append(n)
    return dist


def parse_curriculum(data: object, gmap: GridMap, where: str) -> Curriculum:
    """Build and validate a curriculum from its YAML data against a map's doors."""
    if not isinstance(data, dict):
        raise ConfigError(f'{where}: expected a mapping with stages, advance and episodes')
    unknown = sorted(set(data) - {'name', 'stages', 'advance', 'episodes', 'defaults'})
    if unknown:
        raise ConfigError(f'{where}: unknown key {unknown[0]!r}')
    adv = data.get('advance') or {}
    if not isinstance(adv, dict):
        raise ConfigError(f'{where}.advance: expected a mapping')
    bad = sorted(set(adv) - {'window', 'success_rate', 'max_improvement', 'max_spread',
                             'budget_share'})
    if bad:
        raise ConfigError(f'{where}.advance: unknown key {bad[0]!r}')
    rule = AdvanceRule(
        window=check_value(f'{where}.advance.window', adv.get('window', 50), int, {'lo': 1}),
        success_rate=check_value(f'{where}.advance.success_rate', adv.get('success_rate', 0.95),
                                 float, {'lo': 0.0, 'hi': 1.0}),
        max_improvement=check_value(f'{where}.advance.max_improvement',
                                    adv.get('max_improvement', 0.05), float, {'lo': 0.0}),
        max_spread=check_value(f'{where}.advance.max_spread', adv.get('max_spread', 0.5), float,
                               {'lo': 0.0}),
        budget_share=None if adv.get('budget_share') is None else check_value(
            f'{where}.advance.budget_share', adv['budget_share'], float, {'lo': 1.0}))
    episodes = data.get('episodes')
    if episodes == 'auto':
        episodes = auto_episodes(gmap)
    episodes = check_value(f'{where}.episodes', episodes, int, {'lo': 1})
    defaults = data.get('defaults') or {}
    raw = data.get('stages')
    if raw == 'from_map':
        raw = derive_stages(gmap)
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f'{where}.stages: expected a non-empty list of stages or "from_map"')
    stages = []
    for i, item in enumerate(raw):
        key = f'{where}.stages[{i}]'
        if not isinstance(item, dict):
            raise ConfigError(f'{key}: expected a mapping')
        item = {**defaults, **item}
        bad = sorted(set(item) - {'name', 'closed', 'p_closed', 'buttons_live', 'min_episodes',
                                  'max_episodes', 'require_event'})
        if bad:
            raise ConfigError(f'{key}: unknown key {bad[0]!r}')
        name = item.get('name')
        if not isinstance(name, str) or not name:
            raise ConfigError(f'{key}.name: expected a stage name')
        closed = item.get('closed', [])
        if closed == 'all':
            closed = list(gmap.door_labels)
        if not isinstance(closed, list):
            raise ConfigError(f'{key}.closed: expected a list of door digits or "all"')
        idx = []
        for d in closed:
            label = str(d)
            if label not in gmap.door_labels:
                raise ConfigError(f'{key}.closed: door {label!r} is not on map {gmap.name} '
                                  f'(doors: {", ".join(gmap.door_labels) or "none"})')
            idx.append(gmap.door_labels.index(label))
        p = item.get('p_closed')
        if p is not None:
            p = check_value(f'{key}.p_closed', p, float, {'lo': 0.0, 'hi': 1.0})
            if idx:
                raise ConfigError(f'{key}: give closed or p_closed, not both')
        lo = check_value(f'{key}.min_episodes', item.get('min_episodes', 50), int, {'lo': 1})
        hi = check_value(f'{key}.max_episodes', item.get('max_episodes', 1000), int, {'lo': lo})
        stages.append(Stage(name=name, closed=tuple(sorted(idx)), p_closed=p,
                            buttons_live=check_value(f'{key}.buttons_live',
                                                     item.get('buttons_live', True), bool, {}),
                            min_episodes=lo, max_episodes=hi,
                            require_event=_event_name(f'{key}.require_event',
                                                      item.get('require_event'))))
    return Curriculum(name=str(data.get('name', Path(where).stem)), stages=tuple(stages),
                      rule=rule, episodes=episodes, source=where)


LEARNER_EVENTS = ('general_policy_acquired', 'tree_learned', 'contingency_added')


def _event_name(key: str, value: object) -> str | None:
    if value is None:
        return None
    if value not in LEARNER_EVENTS:
        raise ConfigError(f'{key}: unknown learner event {value!r} '
                          f'(known: {", ".join(LEARNER_EVENTS)})')
    return str(value)


def load_curriculum(path: str | Path, gmap: GridMap) -> Curriculum:
    return parse_curriculum(load_yaml(path), gmap, str(path))
