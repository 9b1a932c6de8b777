"""The JSON messages and files: ``episode_stats``, ``learner_events``, ``curriculum_status``
(``std_msgs/String``, one JSON object each), ``foxglove_view``'s ``learning_curve`` and the
nodes' result files.

``learner_events`` has one message per episode, with the learner's events since the previous
one (the teacher's ``record`` takes them, as in the batch runner).
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import math
from typing import Any

import numpy as np
from std_msgs.msg import String

from ..core import results
from .messages import BadMessage

@dataclass(frozen=True, slots=True)
class EpisodeStats:
    """The part of an ``episode_stats`` message the teacher decides on."""

    episode: int
    stage: int
    steps: int
    reward: float
    success: bool
    data: dict


def jsonable(obj: Any) -> Any:
    """Plain JSON data: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def json_msg(obj: Any) -> String:
    return String(data=json.dumps(jsonable(obj), allow_nan=False, separators=(',', ':')))


def _no_constants(name: str) -> None:
    raise BadMessage(f'JSON holds {name}, not a finite number')


def decode_json(msg: String) -> dict:
    try:
        data = json.loads(msg.data, parse_constant=_no_constants)
    except BadMessage:
        raise
    except ValueError as exc:
        raise BadMessage(f'not JSON: {exc}') from None
    if not isinstance(data, dict):
        raise BadMessage(f'expected a JSON object, got {type(data).__name__}')
    return data


def decode_learner_report(msg: String) -> tuple[int, list[dict]]:
    """Validate a ``learner_events`` message: ``(episode, events)``, each event a JSON object
    with an ``event`` name."""
    data = decode_json(msg)
    episode, events = data.get('episode'), data.get('events')
    if isinstance(episode, bool) or not isinstance(episode, int) or episode < 0:
        raise BadMessage(f'episode is {episode!r}, expected an integer >= 0')
    if not isinstance(events, list):
        raise BadMessage(f'events is {events!r}, expected a list')
    for ev in events:
        if not isinstance(ev, dict) or not isinstance(ev.get('event'), str):
            raise BadMessage(f'an event without a name: {str(ev)[:80]}')
    return episode, events


def decode_episode_stats(msg: String, n_stages: int) -> EpisodeStats:
    """Validate an ``episode_stats`` message for the teacher."""
    data = decode_json(msg)
    missing = [k for k in ('episode', 'stage', 'steps', 'reward', 'success') if k not in data]
    if missing:
        raise BadMessage(f'episode_stats lacks {", ".join(missing)}')

    def integer(key: str, lo: int) -> int:
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise BadMessage(f'{key} is {v!r}, expected an integer >= {lo}')
        return v

    episode, stage, steps = integer('episode', 0), integer('stage', 0), integer('steps', 0)
    if stage >= n_stages:
        raise BadMessage(f'unknown stage {stage} (the curriculum has 0..{n_stages - 1})')
    reward = data['reward']
    if isinstance(reward, bool) or not isinstance(reward, (int, float)) or not math.isfinite(
            reward):
        raise BadMessage(f'reward is {reward!r}, expected a finite number')
    if not isinstance(data['success'], bool):
        raise BadMessage(f'success is {data["success"]!r}, expected true or false')
    return EpisodeStats(episode, stage, steps, float(reward), data['success'], data)


def write_json(path: str, obj: Any) -> None:
    """Write JSON atomically (``core.results``: a temporary file, then a rename)."""
    results.write_json(path, jsonable(obj))


# foxglove_view's learning_curve channel: one message per episode, from its episode_stats.
LEARNING_CURVE_SCHEMA = {
    'type': 'object', 'title': 'prospective_repair learning curve point',
    'properties': {
        'episode': {'type': 'integer', 'description': 'episode number, from 0'},
        'reward': {'type': 'number', 'description': "the episode's cumulative reward"},
        'steps': {'type': 'integer', 'description': 'agent steps in the episode'},
        'success': {'type': 'boolean', 'description': 'the goal was reached'},
        'stage': {'type': 'integer', 'description': "the teacher's stage index"},
        'stage_name': {'type': 'string', 'description': 'the stage, e.g. close_door_2'},
    },
    'required': ['episode', 'reward', 'steps', 'success', 'stage', 'stage_name'],
}


def learning_curve_point(data: dict) -> dict:
    """The learning-curve message of one decoded ``episode_stats``; BadMessage if it lacks a
    field."""
    try:
        point = {'episode': int(data['episode']), 'reward': float(data['reward']),
                 'steps': int(data['steps']), 'success': bool(data['success']),
                 'stage': int(data['stage'])}
    except (KeyError, TypeError, ValueError) as exc:
        raise BadMessage(f'episode_stats without a usable {exc}') from None
    point['stage_name'] = str(data.get('stage_name', point['stage']))
    return point
