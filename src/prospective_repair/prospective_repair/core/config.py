"""Typed configuration objects, one per component, filled from ``config/*.yaml`` or node
parameters.

Each field is documented where it is declared and carries its valid range, so a YAML file and a
ROS parameter are validated by the same code and a bad value is named with where it came from.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type or out of range."""


def _spec(default: Any, lo: float | None = None, hi: float | None = None, doc: str = '') -> Any:
    return field(default=default, metadata={'lo': lo, 'hi': hi, 'doc': doc})


@dataclass(frozen=True)
class WorldConfig:
    """The world's rewards and episode limit."""

    step_cap: int = _spec(2000, 1, 2**31 - 1, 'steps after which an episode ends as a failure')
    step_reward: float = _spec(-0.01, None, None, 'reward of every action')
    goal_reward: float = _spec(1.0, None, None, 'reward added on entering the goal')
    indicators_per_cell: int = _spec(3, 0, 9, 'door-status indicator bits shown in every cell')


@dataclass(frozen=True)
class QConfig:
    """Tabular epsilon-greedy Q-learning (the paper's parameters by default)."""

    gamma: float = _spec(1.0, 0.0, 1.0, 'discount factor')
    alpha: float = _spec(0.1, 0.0, 1.0, 'learning rate')
    epsilon: float = _spec(0.1, 0.0, 1.0, 'exploration probability')
    q_init_scale: float = _spec(1e-4, 0.0, None, 'initial Q values are uniform in [0, scale)')


@dataclass(frozen=True)
class EvalConfig:
    """The final evaluation over every door configuration (SPEC section 5)."""

    epsilon: float = _spec(0.1, 0.0, 1.0, 'exploration of the epsilon-greedy evaluation')
    episodes_per_config: int = _spec(10, 1, None, 'epsilon-greedy episodes per configuration')


@dataclass(frozen=True)
class RepairConfig:
    """Prospective repair (Algorithm 1): the failure rule, the data set D, the classifier g and
    the search for the compensatory policy pi_g."""

    failure_factor: float = _spec(
        3.0, 1.0, None, 'an episode fails when it takes more than this times the mean steps of '
        "the schema's recent successes, exploration on (SPEC P8)")
    failure_margin: float = _spec(
        10.0, 0.0, None, 'steps added to every failure budget: a few random moves cost the same '
        'whatever the length of the path (without it a 2-step pi_g fails after 7 steps)')
    repeated_failures: int = _spec(
        3, 1, None, 'failures among the last failure_window activations of a policy that start '
        'its repair (a failure rate, SPEC P11)')
    failure_window: int = _spec(10, 1, None, "a policy's recent activations judged for that rate")
    failure_memory: int = _spec(30, 1, None, "a policy's most recent failures kept for D")
    baseline_window: int = _spec(50, 1, None, 'recent successes averaged for the failure budget')
    snapshot: int = _spec(50, 1, None, 'successes of the first context kept for D')
    success_memory: int = _spec(100, 1, None, 'later successes kept for D')
    coverage: float = _spec(0.5, 0.0, 1.0,
                            'a cell is a feature of D if visited in this share of the failures')
    success_coverage: float = _spec(0.1, 0.0, 1.0, '... and in this share of the successes')
    tree_max_depth: int = _spec(3, 1, None, 'depth limit of the C4.5-style tree')
    significance: float = _spec(
        0.01, 0.0, 1.0, "g's root split must pass a one-sided Fisher test at this level, divided "
        'by the number of percepts that vary in D (else D grows until it does)')
    candidate_agreement: float = _spec(
        0.9, 0.0, 1.0, "a candidate trigger reads like g's percept on this share of the "
        'activations where both were seen, of those where g rejects and of those where it '
        'rejects itself (the same door)')
    trigger_slack: float = _spec(
        0.05, 0.0, None, 'a trigger later along the failing policy is kept over the cheapest one '
        'if it costs at most this fraction more: the repair widens its scope only when that '
        'pays')
    rounds: int = _spec(5, 1, None, 'most episodes pi_g is tried from one candidate trigger')
    measure_last: int = _spec(2, 1, None, 'last sub-episodes averaged to measure a candidate')
    subgoal_reward: float = _spec(1.0, None, None, "R': reward for restoring the percept")
    button_cost: float = _spec(
        0.03, 0.0, None, "R' charged for a step into another contingency's button (its restore "
        'cell): the step toggles that door, which the other may have opened; three steps of the '
        'default step reward, so a pi_g goes round such a cell where that costs two steps')
    known_visits: int = _spec(
        10, 1, None, 'a policy knows its way from a cell that this many of its successful '
        'activations passed; pi_g retraces its steps after restoring until its parent does '
        '(SPEC P3)')
    replay_sweeps: int = _spec(3, 0, None,
                               'backward replays of a successful pi_g sub-episode (0: none)')
    replay_alpha: float = _spec(1.0, 0.0, 1.0, 'learning rate of those replays')
    probe_after: int = _spec(30, 1, None, 'successes in a row before pi is probed greedily')
    probe_every: int = _spec(20, 1, None, 'episodes between greedy probes of pi (P7)')
    check_every: int = _spec(
        10, 1, None, "after the first context, every this many episodes pi' runs greedily (a "
        'check; exploration resumes once an activation runs over its budget): exploration can '
        'hide a failure, such as a door the robot closes itself and reopens only by chance')
    check_failures: int = _spec(2, 1, None, 'failed checks of a policy in a row that start its '
                                            'repair')
    ablation_tests: int = _spec(
        2, 0, None, 'checks in which a new contingency is held back where it would fire: if its '
        'policy reaches its goal greedily without it every time, it is not needed and is '
        'removed (0: never test)')
    feature_strikes: int = _spec(
        2, 1, None, "failed activations armed by one of a contingency's percepts, none of them "
        'restored, after which that percept no longer arms it (it shows another door)')
    undo_handoffs: int = _spec(
        2, 1, None, 'two contingencies serving one policy undo each other when, in one '
        "activation of it, each took over this many times right after the other's restore "
        '(a button that closes the door the other opened): the newer one is removed, and its '
        "percepts are left out of that policy's later trees")
    max_repair_episodes: int = _spec(
        120, 1, None, 'most episodes one repair may take with pi_g running (and as many more '
        'in which the failing context did not occur)')
    refine_after: int = _spec(
        20, 0, None, "a merged contingency's takeovers after which the learner looks for "
        'percepts earlier along its parent that predict them, to move its trigger there if '
        'that is cheaper (0: never)')
    refine_lookups: int = _spec(
        3, 0, None, 'most such looks per contingency (every refine_after takeovers)')

    def budget_for(self, mean_steps: float) -> float:
        """The failure budget of a policy whose successful activations take ``mean_steps`` of
        its own steps (SPEC P8)."""
        return self.failure_factor * mean_steps + self.failure_margin


@dataclass(frozen=True)
class LearningConfig:
    """Everything ``config/learning.yaml`` holds."""

    world: WorldConfig = field(default_factory=WorldConfig)
    q_learning: QConfig = field(default_factory=QConfig)
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    repair: RepairConfig = field(default_factory=RepairConfig)


# The sections of the learning file, in its order.
LEARNING_SECTIONS = tuple(f.name for f in dataclasses.fields(LearningConfig))

T = TypeVar('T')


def from_mapping(cls: type[T], data: Any, where: str) -> T:
    """Build dataclass ``cls`` from a mapping, validating names, types and ranges."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f'{where}: expected a mapping, got {type(data).__name__}')
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f'{where}: unknown key {unknown[0]!r} (known: {", ".join(fields)})')
    values = {}
    for name, value in data.items():
        f = fields[name]
        key = f'{where}.{name}'
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if dataclasses.is_dataclass(default):
            values[name] = from_mapping(type(default), value, key)
        else:
            values[name] = check_value(key, value, type(default), f.metadata)
    return cls(**values)


def check_value(key: str, value: Any, kind: type, meta: Any) -> Any:
    """Coerce ``value`` to ``kind`` (int, float, bool or str) and check its range."""
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f'{key}: expected true or false, got {value!r}')
        return value
    if kind in (int, float):
        if kind is float and isinstance(value, str):
            try:  # YAML 1.1 reads 1e-4 (no dot) as a string
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'{key}: expected a number, got {value!r}')
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f'{key}: expected a finite number, got {value!r}')
        if kind is int:
            if value != int(value):
                raise ConfigError(f'{key}: expected an integer, got {value!r}')
            value = int(value)
            if abs(value) >= 2**63:
                raise ConfigError(f'{key}: {value} does not fit a 64-bit integer')
        try:
            value = kind(value)
        except OverflowError:
            raise ConfigError(f'{key}: {value!r} is too large') from None
        lo, hi = meta.get('lo'), meta.get('hi')
        if lo is not None and value < lo or hi is not None and value > hi:
            raise ConfigError(f'{key}: {value!r} is outside [{lo}, {"inf" if hi is None else hi}]')
        return value
    if not isinstance(value, kind):
        raise ConfigError(f'{key}: expected {kind.__name__}, got {value!r}')
    return value


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file, turning every read or parse problem into a ConfigError naming the file."""
    path = Path(path)
    try:
        with path.open(encoding='utf-8') as fh:
            return yaml.safe_load(fh)
    except OSError as exc:
        raise ConfigError(f'{path}: cannot read: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        at = f':{mark.line + 1}:{mark.column + 1}' if mark else ''
        problem = getattr(exc, 'problem', None) or str(exc)
        raise ConfigError(f'{path}{at}: invalid YAML: {problem}') from None


def load_learning_config(path: str | Path) -> LearningConfig:
    return from_mapping(LearningConfig, load_yaml(path), str(path))
