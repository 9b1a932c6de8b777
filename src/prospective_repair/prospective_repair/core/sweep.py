"""Sweeps: many maps x methods x trials, each cell one trial of ``prospective-experiment``.

A sweep file (YAML) names what to run::

    name: scaling              # optional, a label for the record
    seed: 0                    # the root seed, as prospective-experiment --seed
    trials: 20                 # trials 0..19 of every map and method
                               # (or per method: {prospective: 20, flat-full: 5})
    methods: [prospective, flat-full]
    episodes: {flat-full: 100000}   # optional, per method (default: as prospective-experiment)
    learning: my_learning.yaml   # optional learning file (default: the shipped one)
    overrides: {repair: {rounds: 7}}    # optional, merged into the learning file
    curriculum: ...            # optional curriculum file for every map (default: derived)
    maps:
      - maps/suite/d3_*.txt                          # files (glob patterns allowed)
      - {file: maps/paper_30x30.txt, name: paper}    # one file, its own name or curriculum
      - {name: g3, seeds: [1, 2], generate: {width: 20, height: 12, rooms: 6, doors: 3}}

Relative paths are read from the sweep file's folder. A ``generate`` entry is the world
generator's parameters (``prospective-worlds generate --help``) and one ``seed`` or a list of
``seeds``; each seed is one world, named ``NAME_sSEED``.

Everything is loaded and checked here, before any cell runs: ``load_sweep`` raises ConfigError
(naming the file and the entry) or MapError. A ``Cell`` then carries all its inputs (the map's
text, the learning parameters, the curriculum), so a worker on any machine runs it without
reading a file, and ``run_cell`` gives the same result whichever process runs it: cell i of a
map and method is ``prospective-experiment``'s trial i (the trial's random streams depend only
on the seed and the trial index).
"""

from __future__ import annotations

import ast
import dataclasses
from dataclasses import asdict, dataclass
import functools
import glob
import hashlib
from importlib import metadata
import json
import os
import platform
import socket
import time
import traceback
from pathlib import Path

import numpy as np
import yaml

from . import paths
from .config import check_value, ConfigError, LearningConfig, from_mapping, load_yaml
from .curriculum import Curriculum, parse_curriculum
from .experiment import (CURVE_KEYS, episode_budget, Experiment, ExperimentResult,
                         run_one_trial, summarize)
from .gridmap import GridMap, parse_map, read_map_text
from .mapinfo import describe
from .methods import get_method, METHODS
from .worldgen import (generate_world, GenerationError, params_from_mapping, world_command,
                       WorldParamsError)
from .worldsuite import NAME

# Bumped when a cell's result would change for the same inputs (a new row column, a new
# measure): finished cells of an older format are run again.
CELL_FORMAT = 1
# The libraries whose numbers a trial's result depends on (with the package's own source, the
# code digest: ``code_digest``).
CODE_LIBRARIES = ('numpy', 'numba', 'llvmlite', 'scipy', 'scikit-learn')
SWEEP_KEYS = ('name', 'seed', 'trials', 'methods', 'episodes', 'learning', 'overrides',
              'curriculum', 'maps')


@dataclass(frozen=True)
class SweepMap:
    """One map of a sweep, loaded."""

    name: str
    text: str  # the map, as its file holds it
    source: str  # the file, or the generator's command
    curriculum_path: str  # the curriculum file its prospective cells follow
    curriculum_text: str
    doors: int
    depth: int | None  # mapinfo's deepest door lesson (None: no door ever matters)


@dataclass(frozen=True)
class Cell:
    """One trial of one method on one map, with every input it needs."""

    map: SweepMap
    method: str
    trial: int
    seed: int
    episodes: int
    cfg: LearningConfig

    @property
    def key(self) -> tuple[str, str, int]:
        """(map, method, trial): the cell's place in the table."""
        return self.map.name, self.method, self.trial

    @property
    def label(self) -> str:
        """``map/method/trial i``, for messages."""
        return f'{self.map.name}/{self.method}/trial {self.trial}'

    @property
    def follows_curriculum(self) -> bool:
        """Whether its method runs the teacher's curriculum (the map's curriculum is an input)."""
        return get_method(self.method).curriculum

    @property
    def fingerprint(self) -> str:
        """A digest of every input: a finished cell with the same fingerprint is not run again."""
        reads = get_method(self.method).reads  # (the sections of the file its trial reads)
        doc = {'format': CELL_FORMAT, 'map': self.map.text, 'method': self.method,
               'trial': self.trial, 'seed': self.seed, 'episodes': self.episodes,
               'learning': {k: v for k, v in asdict(self.cfg).items() if k in reads},
               'curriculum': self.map.curriculum_text if self.follows_curriculum else None}
        blob = json.dumps(doc, sort_keys=True, separators=(',', ':')).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


@dataclass(frozen=True)
class Sweep:
    """A sweep file, loaded and checked: ``cells()`` lists what it runs."""

    path: str
    name: str
    seed: int
    trials: dict[str, int]  # method -> trials 0..n-1 of every map
    methods: tuple[str, ...]
    episodes: dict[str, int]  # as given; the others take the method's default
    cfg: LearningConfig
    maps: tuple[SweepMap, ...]
    budgets: dict[tuple[str, str], int]  # (map, method) -> episodes per trial (``_budgets``)

    def budget(self, m: SweepMap, method: str) -> int:
        """Episodes per trial of ``method`` on ``m``."""
        return self.budgets[m.name, method]

    def cells(self) -> list[Cell]:
        """Every cell, in the table's order: map, method, trial."""
        return [Cell(m, method, t, self.seed, self.budget(m, method), self.cfg)
                for m in self.maps for method in self.methods
                for t in range(self.trials[method])]

    def to_json(self) -> dict:
        """The sweep as loaded, for ``DIR/sweep.json``."""
        return {'sweep': self.path, 'name': self.name, 'seed': self.seed,
                'trials': dict(self.trials), 'methods': list(self.methods),
                'learning': asdict(self.cfg),
                'maps': [{'name': m.name, 'source': m.source, 'doors': m.doors,
                          'depth': m.depth, 'curriculum': m.curriculum_path,
                          'episodes': {method: self.budget(m, method)
                                       for method in self.methods}}
                         for m in self.maps]}


def _curriculum(m: SweepMap, gmap: GridMap) -> Curriculum:
    """The map's curriculum from the text the cell carries (a worker reads no file)."""
    try:
        data = yaml.safe_load(m.curriculum_text)
    except yaml.YAMLError as exc:
        raise ConfigError(f'{m.curriculum_path}: invalid YAML: {exc}') from None
    return parse_curriculum(data, gmap, m.curriculum_path)


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file and everything it names."""
    path = Path(path)
    where = str(path)
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f'{where}: expected a mapping with maps, methods, trials and seed')
    unknown = sorted(set(data) - set(SWEEP_KEYS))
    if unknown:
        raise ConfigError(f'{where}: unknown key {unknown[0]!r} (known: {", ".join(SWEEP_KEYS)})')
    for key in ('maps', 'methods', 'trials'):
        if key not in data:
            raise ConfigError(f'{where}: missing key {key!r}')
    base = path.parent
    seed = check_value(f'{where}.seed', data.get('seed', 0), int, {'lo': 0})
    methods = data['methods']
    if isinstance(methods, str):
        methods = [methods]
    if not isinstance(methods, list) or not methods:
        raise ConfigError(f'{where}.methods: expected a list of methods '
                          f'(known: {", ".join(METHODS)})')
    for i, m in enumerate(methods):
        if not isinstance(m, str) or m not in METHODS:
            raise ConfigError(f'{where}.methods[{i}]: unknown method {m!r} '
                              f'(known: {", ".join(METHODS)})')
    if len(set(methods)) != len(methods):
        raise ConfigError(f'{where}.methods: a method is named twice')
    trials = _trials(data['trials'], methods, where)
    episodes = data.get('episodes') or {}
    if not isinstance(episodes, dict):
        raise ConfigError(f'{where}.episodes: expected a mapping of method to episodes')
    for m, n in episodes.items():
        if m not in methods:
            raise ConfigError(f"{where}.episodes: {m!r} is not one of the sweep's methods")
        episodes[m] = check_value(f'{where}.episodes.{m}', n, int, {'lo': 1})
    cfg = _learning(data, base, where)
    default_curriculum = (_file(base, data['curriculum'], f'{where}.curriculum')
                          if data.get('curriculum') is not None
                          else paths.default_curriculum())
    maps = _maps(data['maps'], base, where, default_curriculum)
    return Sweep(where, str(data.get('name') or path.stem), seed, trials, tuple(methods),
                 dict(episodes), cfg, tuple(maps), _budgets(maps, methods, episodes))


def _trials(value: object, methods: list[str], where: str) -> dict[str, int]:
    """``trials``: one count for every method, or a mapping that names each method once."""
    if not isinstance(value, dict):
        n = check_value(f'{where}.trials', value, int, {'lo': 1})
        return dict.fromkeys(methods, n)
    for m in value:
        if m not in methods:
            raise ConfigError(f"{where}.trials: {m!r} is not one of the sweep's methods")
    missing = [m for m in methods if m not in value]
    if missing:
        raise ConfigError(f'{where}.trials: no count for {missing[0]!r} (a mapping names '
                          'every method of the sweep)')
    return {m: check_value(f'{where}.trials.{m}', value[m], int, {'lo': 1}) for m in methods}


def _budgets(maps: list[SweepMap], methods: list[str], episodes: dict[str, int]
             ) -> dict[tuple[str, str], int]:
    """Episodes per trial of each method on each map, worked out once: as given, else as
    prospective-experiment's default (the curriculum's budget for prospective)."""
    out = {}
    for m in maps:
        curriculum = None
        for method in methods:
            if get_method(method).curriculum and curriculum is None:
                curriculum = _curriculum(m, parse_map(m.text, name=m.name))
            out[m.name, method] = episode_budget(
                method, episodes.get(method),
                curriculum if get_method(method).curriculum else None)
    return out


def _learning(data: dict, base: Path, where: str) -> LearningConfig:
    """The learning file (checked as prospective-experiment --config checks it), then the
    sweep's overrides merged in and the result checked again."""
    learning = (_file(base, data['learning'], f'{where}.learning')
                if data.get('learning') is not None else paths.default_learning_config())
    raw = load_yaml(learning)
    cfg = from_mapping(LearningConfig, raw, str(learning))
    overrides = data.get('overrides')
    if overrides is None:
        return cfg
    if not isinstance(overrides, dict):
        raise ConfigError(f"{where}.overrides: expected a mapping like the learning file's")
    return from_mapping(LearningConfig, _merge(raw or {}, overrides, f'{where}.overrides'),
                        f'{where}.overrides (on {learning})')


def _merge(base: dict, over: dict, where: str) -> dict:
    """``over`` merged into ``base``, section by section."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict):
            if out.get(k) is not None and not isinstance(out[k], dict):
                raise ConfigError(f'{where}.{k}: the learning file has no section {k!r} to '
                                  'merge into')
            out[k] = _merge(out.get(k) or {}, v, f'{where}.{k}')
        else:
            out[k] = v
    return out


def _file(base: Path, value: object, key: str) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f'{key}: expected a file path, got {value!r}')
    p = Path(os.path.expanduser(value))
    p = p if p.is_absolute() else base / p
    if not p.is_file():
        raise ConfigError(f'{key}: no such file: {p}')
    return p


def _maps(items: object, base: Path, where: str, curriculum: Path) -> list[SweepMap]:
    if not isinstance(items, list) or not items:
        raise ConfigError(f'{where}.maps: expected a non-empty list of files or generator '
                          'entries')
    out: list[SweepMap] = []
    named: dict[str, str] = {}
    for i, item in enumerate(items):
        key = f'{where}.maps[{i}]'
        for m in _entry(item, base, key, curriculum):
            if m.name in named:
                raise ConfigError(f'{key}: map name {m.name!r} is already used by '
                                  f'{named[m.name]}; give one of them a name')
            named[m.name] = key
            out.append(m)
    return out


def _entry(item: object, base: Path, key: str, curriculum: Path) -> list[SweepMap]:
    if isinstance(item, str):
        if not glob.has_magic(item):
            path = _file(base, item, key)
            return [_from_file(path, path.stem, key, curriculum)]
        pattern = os.path.expanduser(item)
        if not os.path.isabs(pattern):
            pattern = os.path.join(glob.escape(str(base)), pattern)
        files = sorted(glob.glob(pattern))
        if not files:
            raise ConfigError(f'{key}: no file matches {item!r}')
        return [_from_file(Path(f), Path(f).stem, key, curriculum) for f in files]
    if not isinstance(item, dict):
        raise ConfigError(f'{key}: expected a file path or a mapping with file or generate')
    bad = sorted(set(item) - {'file', 'name', 'curriculum', 'generate', 'seed', 'seeds'})
    if bad:
        raise ConfigError(f'{key}: unknown key {bad[0]!r} '
                          '(known: file, name, curriculum, generate, seed, seeds)')
    if item.get('curriculum') is not None:
        curriculum = _file(base, item['curriculum'], f'{key}.curriculum')
    name = item.get('name')
    if name is not None and (not isinstance(name, str) or not NAME.match(name)):
        raise ConfigError(f'{key}.name: expected a name of letters, digits, _ . -, '
                          f'got {name!r}')
    if ('file' in item) == ('generate' in item):
        raise ConfigError(f'{key}: give file or generate (one of them)')
    if 'file' in item:
        if 'seed' in item or 'seeds' in item:
            raise ConfigError(f'{key}: seed and seeds belong to generate entries, not files')
        path = _file(base, item['file'], f'{key}.file')
        return [_from_file(path, name or path.stem, key, curriculum)]
    if name is None:
        raise ConfigError(f'{key}.name: a generate entry needs a name')
    return _generated(item, name, key, curriculum)


def _from_file(path: Path, name: str, key: str, curriculum: Path) -> SweepMap:
    if not NAME.match(name):
        raise ConfigError(f'{key}: map {path} has no usable name; give it one with name:')
    text = read_map_text(path)
    gmap = parse_map(text, name=str(path))  # MapError names file:line:column
    return _loaded(gmap, name, text, str(path), key, curriculum)


def _generated(item: dict, name: str, key: str, curriculum: Path) -> list[SweepMap]:
    if ('seed' in item) == ('seeds' in item):
        raise ConfigError(f'{key}: a generate entry needs seed or seeds (one of them)')
    seeds = item['seeds'] if 'seeds' in item else [item['seed']]
    if not isinstance(seeds, list) or not seeds:
        raise ConfigError(f'{key}.seeds: expected a non-empty list of seeds')
    params = params_from_mapping(item['generate'], f'{key}.generate')
    out = []
    for j, s in enumerate(seeds):
        s = check_value(f'{key}.seeds[{j}]' if 'seeds' in item else f'{key}.seed', s, int,
                        {'lo': 0})
        try:
            world = generate_world(params, s)
        except (WorldParamsError, GenerationError) as exc:
            raise ConfigError(f'{key}.generate: {exc}') from None
        world_name = f'{name}_s{s}' if 'seeds' in item else name
        source = world_command(params, s, world_name)
        out.append(_loaded(world.gmap, world_name, world.text, source, key, curriculum,
                           world.report.depth))
    return out


_NO_DEPTH = object()


def _loaded(gmap: GridMap, name: str, text: str, source: str, key: str, curriculum: Path,
            depth: object = _NO_DEPTH) -> SweepMap:
    try:
        curriculum_text = Path(curriculum).read_text(encoding='utf-8')
    except OSError as exc:
        raise ConfigError(f'{curriculum}: cannot read: {exc.strerror}') from None
    m = SweepMap(name, text, source, str(curriculum), curriculum_text, gmap.n_doors, None)
    try:
        _curriculum(m, gmap)  # checked against this map's doors now
    except ConfigError as exc:
        raise ConfigError(f'{key} ({name}): {exc}') from None
    return dataclasses.replace(m, depth=describe(gmap).depth if depth is _NO_DEPTH else depth)


# --- running a cell (in a worker) -----------------------------------------------------------

@functools.cache
def code_digest(method: str) -> str:
    """A digest of the code that runs a cell of ``method``: the source of the modules of this
    package's ``core`` that such a cell can run (``cell_modules``: every rule a trial follows
    lives there), the Python version (major.minor) and the versions of ``CODE_LIBRARIES``
    ("missing" for one not installed).
    A cell's file keeps the digest of the code that ran it (the worker's), and a rerun runs a
    finished cell again when its code differs from the driver's, as it runs a cell whose inputs
    changed: an edit of the learner cannot leave results of the code before it in the table,
    and leaves those of a method that cannot run the edited module as they are."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in cell_modules(method, root):
        h.update(path.relative_to(root).as_posix().encode() + b'\0')
        h.update(path.read_bytes() + b'\0')
    versions = [f'python {".".join(platform.python_version_tuple()[:2])}']
    versions += [f'{lib} {_version(lib)}' for lib in CODE_LIBRARIES]
    h.update('\n'.join(versions).encode())
    return h.hexdigest()[:16]


def cell_modules(method: str, root: Path) -> list[Path]:
    """The files of the package ``core`` at ``root`` that a cell of ``method`` can run: those
    this module imports, and what they import in turn (``_imported``: relative imports and
    imports of the package by name, in a function too),
    except that the registry of methods (``methods``), which imports every learner, is followed
    into ``method``'s own modules only (those of its record's functions)."""
    registry = root / 'methods.py'
    record = get_method(method)
    own = []
    for f in (record.run_trial, record.summarize_extra):  # (what a cell runs of the record)
        if f is None:
            continue
        if not f.__module__.startswith(f'{__package__}.') or f.__module__.endswith('.methods'):
            raise ValueError(f'method {method!r}: {f.__qualname__} is defined in '
                             f'{f.__module__}, outside the modules of {__package__} that the '
                             'code digest follows (define it in a module of its own there)')
        own.append(root.joinpath(*f.__module__.removeprefix(f'{__package__}.').split('.')))
    seen: set[Path] = set()
    todo = [root / '__init__.py', root / 'sweep.py', registry,
            *(p.with_suffix('.py') for p in own), *(p / '__init__.py' for p in own)]
    while todo:
        path = todo.pop()
        if path in seen or not path.is_file():
            continue
        seen.add(path)
        if path != registry:
            todo.extend(_imported(path, root))
    return sorted(seen)


def _imported(path: Path, root: Path) -> list[Path]:
    """The files under ``root`` (the package ``core``) that the imports of ``path`` name: its
    relative imports and those of the package by name (a package's ``__init__.py`` with each
    of its modules)."""
    found = []
    for node in ast.walk(ast.parse(path.read_bytes(), filename=str(path))):
        if isinstance(node, ast.Import):  # import prospective_repair.core.a.b
            for alias in node.names:
                if alias.name.startswith(f'{__package__}.'):
                    parts = alias.name.removeprefix(f'{__package__}.').split('.')
                    for i in range(1, len(parts) + 1):
                        target = root.joinpath(*parts[:i])
                        found += [target / '__init__.py', target.with_suffix('.py')]
            continue
        if isinstance(node, ast.ImportFrom) and node.level:
            base = path.parent
            for _ in range(node.level - 1):
                base = base.parent
            module = node.module
        elif (isinstance(node, ast.ImportFrom) and node.module
              and (node.module + '.').startswith(f'{__package__}.')):  # this package, by name
            base, module = root, node.module.removeprefix(__package__).lstrip('.') or None
        else:
            continue
        names = ([module] if module
                 else [alias.name for alias in node.names])  # from . import x
        for name in names:
            parts = name.split('.')
            for i in range(1, len(parts) + 1):  # a.b imports a/__init__.py, then a/b
                target = base.joinpath(*parts[:i])
                found += [target / '__init__.py', target.with_suffix('.py')]
            if module:  # from .a import b: b may be a module or a package of package a
                for alias in node.names:
                    target = base.joinpath(*parts, alias.name)
                    found += [target.with_suffix('.py'), target / '__init__.py']
    return [p.resolve() for p in found if p.resolve().is_relative_to(root) and p.is_file()]


def _version(lib: str) -> str:
    try:
        return metadata.version(lib)
    except metadata.PackageNotFoundError:
        return 'missing'


def trial_digest(trial: dict) -> str:
    """A digest of a trial's per-episode curves and final evaluation: equal digests, equal
    results (the determinism the sweep promises, checked by the tests)."""
    h = hashlib.sha256()
    for k in sorted(trial):
        v = trial[k]
        if isinstance(v, np.ndarray) and (k in CURVE_KEYS or k in ('stage',)
                                          or k.startswith(('greedy_', 'epsilon_'))):
            h.update(k.encode())
            h.update(str(v.dtype).encode() + str(v.shape).encode())
            h.update(np.ascontiguousarray(v).tobytes())
    return h.hexdigest()[:16]


def failed(error: str, **more: object) -> dict:
    """The document of a cell that gave no result: its error (and whatever else is known)."""
    return {'status': 'failed', 'error': error, 'wall_s': 0.0, **more}


def run_cell(cell: Cell) -> dict:
    """Run one cell; return its document: the summary and the digest of its trial and where it
    ran, or the error (``sweep_store.row`` makes the table's row from it).

    An exception of the learner is returned as a failed cell (it would fail again: Ray is not
    asked to retry it); a killed worker is Ray's to retry.
    """
    t0 = time.perf_counter()
    where = {'host': socket.gethostname(), 'pid': os.getpid(), 'node': _node_id(),
             'code': code_digest(cell.method)}
    try:
        summary, digest = _run(cell)
    except Exception as exc:  # noqa: BLE001 - any failure of the learner is the cell's result
        return failed(f'{type(exc).__name__}: {exc}', traceback=traceback.format_exc(),
                      **where, wall_s=time.perf_counter() - t0)
    return {'status': 'ok', 'summary': summary, 'digest': digest,
            'wall_s': time.perf_counter() - t0, **where}


def _run(cell: Cell) -> tuple[dict, str]:
    gmap = parse_map(cell.map.text, name=cell.map.name)
    extra = {'curriculum': _curriculum(cell.map, gmap)} if cell.follows_curriculum else {}
    exp = Experiment(method=cell.method, gmap=gmap, cfg=cell.cfg, trials=1,
                     episodes=cell.episodes, seed=cell.seed, map_path=cell.map.source,
                     extra=extra)
    t0 = time.perf_counter()
    trial = run_one_trial(exp, cell.trial)
    result = ExperimentResult(exp, [trial], time.perf_counter() - t0)
    summary = summarize(result)  # its 'trial_0' entries are this cell's trial
    summary.pop('config')  # the sweep's record holds it once
    return summary, trial_digest(trial)


def _node_id() -> str | None:
    try:
        import ray
        if ray.is_initialized():
            return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - outside Ray there is no node
        pass
    return None
