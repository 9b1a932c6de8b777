"""A sweep's folder: what it ran, one file per finished cell, and the table of all of them.

::

    DIR/sweep.json                                  the sweep as loaded (maps, methods, learning)
    DIR/cells/MAP/METHOD/trial_0007.json            one cell: its row, summary, digest, worker
    DIR/results.parquet                             one tidy row per cell of the sweep

A cell's file is written (atomically) as soon as the driver receives its result, and the table is
rewritten (atomically) after it, so a crash or a kill loses at most the cells still running, and
a reader never finds half a file. The cell files are the record: the table is rebuilt from them,
so a rerun of the same sweep skips every cell whose file holds a result for the same inputs (the
cell's fingerprint) and the same code (``sweep.code_digest``: the source the cell's method can
run, and library versions) and adds no row twice; a changed sweep runs only the cells whose
inputs changed or are new, and a changed learner runs its cells again (``reuse_any_code`` keeps
the results of other code instead, each row naming its code). A failed cell is recorded with
its error, and run again by the next run.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .results import atomic_write, write_json
from .sweep import Cell, code_digest, failed, Sweep

TABLE = 'results.parquet'
# The table's columns, one row per cell (README, "Sweeps and the scaling study").
SCHEMA = pa.schema([
    ('map', pa.string()), ('method', pa.string()), ('trial', pa.int32()), ('seed', pa.int64()),
    ('doors', pa.int16()), ('depth', pa.int16()), ('episodes', pa.int64()),
    ('status', pa.string()), ('converged', pa.bool_()),
    ('episodes_to_convergence', pa.int64()), ('agent_steps_to_convergence', pa.int64()),
    ('agent_steps', pa.int64()), ('greedy_success_rate', pa.float64()),
    ('greedy_steps_over_optimum', pa.float64()), ('epsilon_success_rate', pa.float64()),
    ('final_mean_reward', pa.float64()), ('curriculum_finished', pa.bool_()),
    ('contingencies', pa.int32()), ('error', pa.string()), ('digest', pa.string()),
    ('cell', pa.string()), ('code', pa.string()), ('wall_s', pa.float64()),
])
ROW_COLUMNS = tuple(SCHEMA.names)


def row(cell: Cell, doc: dict) -> dict:
    """The tidy row of a finished (or failed) cell from its document (``sweep.run_cell``): the
    same for the same inputs, wall_s aside. ``episodes_to_convergence`` and
    ``agent_steps_to_convergence`` are the common per-trial measure (the summary's
    ``convergence``), not the summary's first reading of the same name."""
    out = dict.fromkeys(ROW_COLUMNS)
    out.update(map=cell.map.name, method=cell.method, trial=cell.trial, seed=cell.seed,
               doors=cell.map.doors, depth=cell.map.depth, episodes=cell.episodes,
               status=doc['status'], cell=cell.fingerprint, code=doc.get('code'),
               wall_s=float(doc['wall_s']))
    if doc['status'] != 'ok':
        out['error'] = doc['error']
        return out
    s = doc['summary']
    cv = s['convergence']
    ev = s['final_evaluation']
    out.update(converged=cv['converged_trials'] == 1,
               episodes_to_convergence=cv['episodes_per_trial'][0],
               agent_steps_to_convergence=cv['agent_steps_per_trial'][0],
               agent_steps=s['agent_steps'],
               greedy_success_rate=ev['greedy']['success_rate'],
               greedy_steps_over_optimum=ev['greedy']['mean_steps_over_optimum'],
               epsilon_success_rate=ev['epsilon']['success_rate'],
               final_mean_reward=s['final_mean_reward'], digest=doc['digest'])
    if 'trials_finishing_curriculum' in s:
        out['curriculum_finished'] = s['trials_finishing_curriculum'] == 1
        out['contingencies'] = s['contingencies_per_trial'][0]
    return out




class SweepStore:
    """The folder of one sweep; the driver is its only writer."""

    def __init__(self, out: Path, sweep: Sweep, reuse_any_code: bool = False) -> None:
        self.out = Path(out)
        self.sweep = sweep
        self.cells = sweep.cells()
        self.rows: dict[tuple, dict] = {}  # key -> row, for the cells of this sweep
        # The driver's code per method: what a finished cell's code is compared with.
        self.code = {method: code_digest(method) for method in sweep.methods}
        self.reuse_any_code = reuse_any_code
        self.other_code = 0  # finished cells that ``open`` found run by other code
        if self.out.exists() and not self.out.is_dir():
            raise ValueError(f'--out {self.out} exists and is not a folder')

    def open(self) -> list[Cell]:
        """Write the sweep's record, load every earlier result of its cells, and return the
        cells still to run (those without a result for the same inputs and code; the results of
        other code are counted in ``other_code`` and left out of the table until run again)."""
        self.out.mkdir(parents=True, exist_ok=True)
        write_json(self.out / 'sweep.json', self.sweep.to_json())
        todo = []
        self.other_code = 0
        for cell in self.cells:
            doc = self._read(cell)
            if (doc is not None and doc['row']['status'] == 'ok' and not self.reuse_any_code
                    and doc['row']['code'] != self.code[cell.method]):
                self.other_code += 1
                doc = None
            if doc is not None:
                self.rows[cell.key] = doc['row']
            if doc is None or doc['row']['status'] != 'ok':
                todo.append(cell)
        return todo

    def _read(self, cell: Cell) -> dict | None:
        """The cell's earlier document if it is for the same inputs; None otherwise (no file,
        another fingerprint, or a file that cannot be read: the cell runs again)."""
        try:
            doc = json.loads(self.path(cell).read_text(encoding='utf-8'))
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or doc.get('cell') != cell.fingerprint:
            return None
        if (doc.get('map'), doc.get('method'), doc.get('trial')) != cell.key:
            return None  # another cell's file (names that differ only in case, say)
        if not isinstance(doc.get('row'), dict):
            return None
        if set(doc['row']) | {'code'} != set(ROW_COLUMNS):
            return None
        doc['row'].setdefault('code', None)  # a file from before the code digest: code unknown
        return doc

    def path(self, cell: Cell) -> Path:
        """The cell's file."""
        return self.out / 'cells' / cell.map.name / cell.method / f'trial_{cell.trial:04d}.json'

    def record(self, cell: Cell, doc: dict) -> dict:
        """Keep a finished cell's result: its file first, then its row. Returns the row. A
        document that cannot be made a row or written (a summary that is not JSON) is
        recorded as a failed cell instead, naming why."""
        try:
            return self._record(cell, doc)
        except (KeyError, TypeError, ValueError) as exc:
            return self._record(cell, failed(f'the result could not be recorded: '
                                             f'{type(exc).__name__}: {exc}'))

    def _record(self, cell: Cell, doc: dict) -> dict:
        r = row(cell, doc)
        path = self.path(cell)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, {'cell': cell.fingerprint, 'map': cell.map.name, 'method': cell.method,
                          'trial': cell.trial, 'row': r, **doc})
        self.rows[cell.key] = r
        return r

    def write_table(self) -> Path:
        """``results.parquet``: the rows of this sweep's recorded cells, in the sweep's order."""
        rows = [self.rows[c.key] for c in self.cells if c.key in self.rows]
        table = pa.Table.from_pylist(rows, schema=SCHEMA)
        return atomic_write(self.out / TABLE, lambda tmp: pq.write_table(table, tmp))


def read_table(out: Path) -> list[dict]:
    """The rows of ``DIR/results.parquet`` as dictionaries (pandas users:
    ``pandas.read_parquet(DIR / 'results.parquet')``)."""
    return pq.read_table(Path(out) / TABLE).to_pylist()
