"""Checkpoints of a ``ProspectiveLearner``: its whole schema saved between episodes, atomically,
so a learner that is stopped or killed goes on from where it was.

What is saved (``SAVED``): the schema, that is pi and the contingencies (each pi_g, its
features, zone and trigger), with every policy's data set D and judging state (the successes
of the context it was learned in, the recent successes and failures, its budget and recent
outcomes); the repair records and the repair in progress (its candidates and schedule), the
events, the stage, mode and flags, the episode counter, plus the state of the learner's random
generator (``bit_generator.state``).
The learning parameters go into the header and must match on load. Call ``save_checkpoint``
between episodes (after ``step`` returned None): the state of an episode in progress is not
saved.

The file: a magic line, one line of JSON header (format version, payload length and SHA-256,
episode, stage, mode, world shape, learning parameters, time) and the payload, a pickle of the
state. ``save_checkpoint`` writes through ``results.atomic_write`` (durable): a temporary file
in the same folder, fsynced; then it moves the current checkpoint (if it verifies) to
``<name>.prev`` and renames the new one into place, so a crash at any moment leaves a good
checkpoint. ``load_checkpoint`` refuses a file that is truncated, corrupt, of another format or
made with other parameters, with a message that says which, and then falls back to
``<name>.prev``. The payload is unpickled only after its checksum matched, and only with the
classes a learner is made of.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import datetime
import hashlib
import io
import json
import os
from pathlib import Path
import pickle

import numpy as np

from .config import LearningConfig
from .repair import ProspectiveLearner
from .results import atomic_write

MAGIC = b'prospective_repair learner checkpoint\n'
FORMAT = 1
# The learner's attributes a checkpoint holds; every other attribute is derived or given anew.
SAVED = ('width', 'height', 'n_indicators', 'root', 'pi_frozen', 'contingencies', 'repairs',
         'events', 'mode', 'stage', 'episode', 'learning', 'acquired', 'epsilon', '_streak',
         '_last_probe', '_last_check', '_repair')
# Given when loading (cfg and its sections, the generator whose state is restored) or derived.
# (``_pending`` is None between episodes, where checkpoints are written.)
NOT_SAVED = ('cfg', 'qc', 'rc', '_draws', '_plain', 'n_cells', '_ep', '_pending')
_MAX_HEADER = 1 << 20


class CheckpointError(ValueError):
    """A checkpoint cannot be used; the text says which file and why."""


@dataclass
class Checkpoint:
    """A loaded checkpoint: the learner, what the caller saved beside it, the header, the file
    it came from and, when the newest file was refused, why."""

    learner: ProspectiveLearner
    extra: dict
    header: dict
    path: Path
    refused: list[str] = field(default_factory=list)


def prev_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    return p.with_name(p.name + '.prev')


def save_checkpoint(learner: ProspectiveLearner, path: str | os.PathLike,
                    extra: dict | None = None) -> Path:
    """Write the learner's checkpoint to ``path`` atomically; the checkpoint it replaces is
    kept as ``<path>.prev`` if it verifies. ``extra`` (picklable plain data, e.g. a node's
    counters) is saved beside it. Returns the path."""
    path = Path(path)
    state = {name: getattr(learner, name) for name in SAVED}
    payload = pickle.dumps({'state': state, 'rng': learner.rng.bit_generator.state,
                            'rng_type': type(learner.rng.bit_generator).__name__,
                            'extra': dict(extra or {})}, protocol=pickle.HIGHEST_PROTOCOL)
    header = {
        'format': FORMAT, 'payload_bytes': len(payload),
        'sha256': hashlib.sha256(payload).hexdigest(),
        'episode': int(learner.episode), 'stage': int(learner.stage), 'mode': learner.mode,
        'contingencies': len(learner.contingencies),
        'shape': [learner.width, learner.height, learner.n_indicators],
        'learning': dataclasses.asdict(learner.cfg),
        'created': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
    }
    head = json.dumps(header, separators=(',', ':'), allow_nan=False).encode() + b'\n'
    path.parent.mkdir(parents=True, exist_ok=True)

    def keep_previous() -> None:
        if path.exists():
            try:
                _read(path)
            except CheckpointError:
                pass  # the current file is bad: keep the .prev there is, overwrite this one
            else:
                os.replace(path, prev_path(path))

    return atomic_write(path, lambda tmp: tmp.write_bytes(MAGIC + head + payload), durable=True,
                        before_replace=keep_previous)


def load_checkpoint(path: str | os.PathLike, cfg: LearningConfig, rng: np.random.Generator,
                    shape: tuple[int, int, int] | None = None,
                    fallback: bool = True) -> Checkpoint:
    """The learner saved at ``path``, driven by ``rng`` from now on (its state is set to the
    saved one). Refuses (CheckpointError) a truncated, corrupt or foreign file, one of another
    world ``shape`` (width, height, indicator bits) or other learning parameters; with
    ``fallback`` it then tries ``<path>.prev`` and says in ``refused`` why it had to."""
    path = Path(path)
    candidates = [path, prev_path(path)] if fallback else [path]
    refused: list[str] = []
    for p in candidates:
        if p != path and not p.exists():
            break
        try:
            header, data = _read(p)
            learner = _restore(p, header, data, cfg, rng, shape)
        except CheckpointError as exc:
            refused.append(str(exc))
            continue
        return Checkpoint(learner, data['extra'], header, p, refused)
    msg = '; '.join(refused)
    if fallback and not prev_path(path).exists():
        msg += f' (and there is no {prev_path(path).name} to fall back to)'
    raise CheckpointError(msg)


def read_header(path: str | os.PathLike) -> dict:
    """The header of a checkpoint, after checking the whole file; CheckpointError if bad."""
    return _read(Path(path))[0]


# -- the file ---------------------------------------------------------------------------------
def _read(path: Path) -> tuple[dict, dict]:
    try:
        blob = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f'{path}: no checkpoint there') from None
    except OSError as exc:
        raise CheckpointError(f'{path}: cannot read it ({exc.strerror})') from None
    if not blob:
        raise CheckpointError(f'{path}: empty file, not a checkpoint')
    if not blob.startswith(MAGIC):
        if MAGIC.startswith(blob):
            raise CheckpointError(f'{path}: truncated ({len(blob)} bytes, inside the magic)')
        raise CheckpointError(f'{path}: not a learner checkpoint')
    end = blob.find(b'\n', len(MAGIC), len(MAGIC) + _MAX_HEADER)
    if end < 0:
        raise CheckpointError(f'{path}: truncated or damaged: no complete header line')
    try:
        header = json.loads(blob[len(MAGIC):end])
        fmt, size, digest = header['format'], header['payload_bytes'], header['sha256']
    except (ValueError, KeyError, TypeError):
        raise CheckpointError(f'{path}: damaged header') from None
    if fmt != FORMAT:
        raise CheckpointError(f'{path}: checkpoint format {fmt}, this version reads {FORMAT}')
    payload = blob[end + 1:]
    if len(payload) < size:
        raise CheckpointError(f'{path}: truncated: {len(payload)} of {size} payload bytes')
    if len(payload) > size:
        raise CheckpointError(f'{path}: corrupt: {len(payload) - size} bytes after the payload')
    if hashlib.sha256(payload).hexdigest() != digest:
        raise CheckpointError(f'{path}: corrupt: the payload does not match its checksum')
    try:
        data = _Unpickler(io.BytesIO(payload)).load()
    except Exception as exc:  # noqa: BLE001 - checksummed but unreadable: refuse, say why
        raise CheckpointError(f'{path}: corrupt payload ({type(exc).__name__}: {exc})') from None
    if not isinstance(data, dict) or set(data.get('state', {})) != set(SAVED):
        raise CheckpointError(f'{path}: the payload is not a learner state of this version')
    return header, data


class _Unpickler(pickle.Unpickler):
    """Only the classes a learner's state is made of."""

    _BUILTINS = {'set', 'frozenset', 'dict', 'list', 'tuple', 'int', 'float', 'bool', 'str',
                 'bytes', 'complex', 'slice', 'range'}

    def find_class(self, module: str, name: str):
        if (module == 'builtins' and name in self._BUILTINS) \
                or (module == 'collections' and name in ('deque', 'OrderedDict')) \
                or module == 'numpy' or module.startswith(('numpy.', 'prospective_repair.core.')):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f'{module}.{name} is not part of a learner state')


def _restore(path: Path, header: dict, data: dict, cfg: LearningConfig, rng: np.random.Generator,
             shape: tuple[int, int, int] | None) -> ProspectiveLearner:
    saved_shape = tuple(header.get('shape', ()))
    if shape is not None and saved_shape != tuple(shape):
        raise CheckpointError(f'{path}: made for a {saved_shape[0]} x {saved_shape[1]} world with '
                              f'{saved_shape[2]} indicator bits, not {shape[0]} x {shape[1]} '
                              f'with {shape[2]}')
    now = dataclasses.asdict(cfg)
    if header.get('learning') != now:
        diff = [f'{sec}.{k}' for sec, fields in now.items() for k, v in fields.items()
                if header.get('learning', {}).get(sec, {}).get(k) != v]
        raise CheckpointError(f'{path}: saved with other learning parameters '
                              f'({", ".join(diff[:5]) or "sections differ"})')
    if data.get('rng_type') != type(rng.bit_generator).__name__:
        raise CheckpointError(f'{path}: saved with a {data.get("rng_type")} generator, not '
                              f'{type(rng.bit_generator).__name__}')
    state = data['state']
    width, height, k = state['width'], state['height'], state['n_indicators']
    # Built on a throwaway generator (the constructor draws pi), then given the saved state.
    learner = ProspectiveLearner(width, height, k, cfg, np.random.default_rng(0))
    for name, value in state.items():
        setattr(learner, name, value)
    # The configuration is given anew (it matched the header): every part that holds it
    # gets the loaded one.
    for policy in [learner.root, *(c.policy for c in learner.contingencies)]:
        policy.rc = cfg.repair
        policy.__dict__.setdefault('futile', set())  # (checkpoints written before it existed)
        policy.__dict__.setdefault('given_up', set())
    for c in learner.contingencies:
        c.__dict__.setdefault('rejoin', frozenset())  # (... and before these)
        c.__dict__.setdefault('rejoins', 0)
    if learner._repair is not None:
        learner._repair.rc = cfg.repair
        learner._repair.contingency.policy.rc = cfg.repair
        learner._repair.contingency.policy.__dict__.setdefault('futile', set())
        learner._repair.contingency.policy.__dict__.setdefault('given_up', set())
        learner._repair.__dict__.setdefault('reached', frozenset())
    learner._ep = None
    rng.bit_generator.state = data['rng']
    learner.rng = rng
    return learner
