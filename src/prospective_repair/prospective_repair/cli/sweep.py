"""``prospective-sweep SWEEP.yaml --out DIR``: every cell of a sweep as a Ray task.

Ray starts on this machine by default (one worker per core, or ``--workers``); ``--address``
joins a running cluster (``ray start --head`` on one machine, ``ray start --address`` on the
others, each with this package installed). Each cell (map x method x trial) is one task of one
CPU; the driver keeps at most one task per worker slot in flight, heaviest cells first, records
each result in ``DIR`` as it arrives (``core.sweep_store``) and rewrites ``results.parquet``.

A killed worker is Ray's to retry (``--retries``, default 3); a cell whose learner raises is
recorded as failed with its error and the sweep goes on; Ctrl-C stops the running cells, keeps
every finished one and exits with 130. A rerun skips the finished cells.

``kill PID`` (SIGTERM) stops it as Ctrl-C does (a sweep started in the background ignores
SIGINT, as every program started so does), and it exits with 143.

Exit status: 0 every cell finished, 1 some cell failed, 2 a bad sweep file, 130 interrupted
(Ctrl-C), 143 stopped (SIGTERM).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
import logging
import os
from pathlib import Path
import signal
import socket
import sys
import time
from types import ModuleType

import psutil
from tqdm import tqdm

from . import (ignore_stops, quiet_on_closed_stdout, raise_terminated, stopped_status,
               Terminated)
from ..core.config import ConfigError
from ..core.gridmap import MapError
from ..core.sweep import Cell, failed, load_sweep, run_cell
from ..core.sweep_store import SweepStore, TABLE

RETRIES = 3
# Ray's shared object store: the cells' results are small documents, so keep it small on a
# machine shared with other work (Ray's default is 30% of the memory).
OBJECT_STORE_BYTES = 256 * 1024 * 1024
# After ray.shutdown(): how long the processes Ray started here may take to end (its workers end
# on their own once they notice the raylet is gone) before the sweep kills them.
STOP_WAIT_S = 10.0


@dataclass
class SweepReport:
    """What a run of ``run_sweep`` did."""

    cells: int
    skipped: int  # finished by an earlier run
    other_code: int  # finished by an earlier run of other code, so run again
    done: int
    failed: int
    interrupted: bool
    wall_s: float
    stopped_by: str = ''  # the signal that interrupted it: SIGINT (Ctrl-C) or SIGTERM


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='prospective-sweep',
        description='Run every cell (map x method x trial) of a sweep file on Ray; one row per '
                    f'cell in DIR/{TABLE}, written as cells finish. A rerun skips finished cells.')
    p.add_argument('sweep', type=Path, metavar='SWEEP.yaml', help='the sweep file')
    p.add_argument('--out', type=Path, required=True, help='results folder')
    p.add_argument('--address', default=None,
                   help='join a running Ray cluster at this address (default: start Ray on '
                        'this machine)')
    p.add_argument('--workers', type=int, default=None,
                   help='cells run at once (default: every CPU of the cluster; on this machine, '
                        'its cores)')
    p.add_argument('--retries', type=int, default=RETRIES,
                   help=f'times Ray reruns a cell whose worker died (default {RETRIES})')
    p.add_argument('--reuse-any-code', action='store_true',
                   help='keep finished cells that other code ran (another version of this '
                        'package or of its libraries; each row names its code); by default '
                        'they run again')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.workers is not None and args.workers < 1:
            raise ValueError(f'--workers must be at least 1, got {args.workers}')
        if args.retries < 0:
            raise ValueError(f'--retries must be at least 0, got {args.retries}')
        store = SweepStore(args.out, load_sweep(args.sweep), reuse_any_code=args.reuse_any_code)
    except (ConfigError, MapError, ValueError) as exc:
        print(f'prospective-sweep: error: {exc}', file=sys.stderr)
        return 2
    try:
        report = run_sweep(store, address=args.address, workers=args.workers,
                           retries=args.retries, show_progress=not args.quiet)
    except KeyboardInterrupt as exc:  # before any cell ran (importing Ray, opening the folder)
        print('prospective-sweep: interrupted; nothing new run', file=sys.stderr)
        return stopped_status(exc)
    except (ConnectionError, RuntimeError, OSError) as exc:  # Ray, or the results folder
        where = f'--address {args.address}' if args.address else f'--out {args.out}'
        print(f'prospective-sweep: error: {where}: {type(exc).__name__}: {exc}',
              file=sys.stderr)
        return 2
    again = f' ({report.other_code} more by other code: run again)' if report.other_code else ''
    print(f'prospective-sweep: {report.cells} cells: {report.skipped} finished before{again}, '
          f'{report.done} run now, {report.failed} failed'
          f'{", interrupted" if report.interrupted else ""}; {report.wall_s:.1f} s; '
          f'table: {store.out / TABLE}')
    if report.interrupted:
        return 143 if report.stopped_by == 'SIGTERM' else 130
    return 1 if report.failed else 0


def run_sweep(store: SweepStore, address: str | None = None, workers: int | None = None,
              retries: int = RETRIES, show_progress: bool = True,
              runner: Callable[[Cell], dict] = run_cell) -> SweepReport:
    """Run the store's unfinished cells on Ray and record each as it finishes."""
    # Ray reports usage statistics by default; a sweep does not, unless the user asks for it.
    os.environ.setdefault('RAY_USAGE_STATS_ENABLED', '0')
    import ray  # a second or two to import: only when there is a sweep to run

    t0 = time.perf_counter()
    todo = store.open()
    store.write_table()
    report = SweepReport(len(store.cells), len(store.cells) - len(todo), store.other_code, 0, 0,
                         False, 0.0)
    if not todo:
        return report
    started_here = not ray.is_initialized()
    tty = sys.stderr.isatty()
    bar = tqdm(total=len(store.cells), initial=report.skipped, unit='cell', desc='cells',
               disable=not show_progress, dynamic_ncols=True, mininterval=0.5 if tty else 30.0)
    inflight: dict = {}
    foreign: set = set()  # (host, code) of workers whose code is not the driver's, named once
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    before = _children()
    try:
        if started_here:
            _start_ray(ray, address, workers)
        # After Ray's start (its driver installs a SIGTERM handler that exits at once):
        # SIGTERM stops the sweep as Ctrl-C does.
        signal.signal(signal.SIGTERM, raise_terminated)
        slots = workers or max(1, int(ray.cluster_resources().get('CPU', 1)))
        task = ray.remote(num_cpus=1, max_retries=retries)(runner)
        queue = sorted(todo, key=_heaviest_first)
        while queue or inflight:
            while queue and len(inflight) < slots:
                cell = queue.pop(0)
                inflight[task.remote(cell)] = cell
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
            if ready:  # take every result that is in, then write the table once
                ready, _ = ray.wait(list(inflight), num_returns=len(inflight), timeout=0)
            for ref in ready:
                cell = inflight.pop(ref)
                doc = _result(ray, ref)
                warning = other_code_warning(cell, doc, store.code[cell.method], foreign)
                if warning:
                    bar.write(warning, file=sys.stderr)
                store.record(cell, doc)
                report.done += doc['status'] == 'ok'
                report.failed += doc['status'] != 'ok'
                if doc['status'] != 'ok':
                    bar.write(f'prospective-sweep: {cell.label} failed: {doc["error"]}',
                              file=sys.stderr)
            bar.set_postfix_str(f'running {len(inflight)}, failed {report.failed}',
                                refresh=False)
            if ready:
                store.write_table()
                bar.update(len(ready))
            elif tty:
                bar.refresh()  # the elapsed time and the estimate move between finishes
    except KeyboardInterrupt as exc:
        report.interrupted = True
        report.stopped_by = 'SIGTERM' if isinstance(exc, Terminated) else 'SIGINT'
        ignore_stops()  # a second Ctrl-C or kill must not cut the rest
        if not started_here:  # Ray is the caller's and stays up: end the running cells
            for ref in inflight:
                ray.cancel(ref, force=True)
            ray.wait(list(inflight), num_returns=len(inflight), timeout=STOP_WAIT_S)
        # Ray started here is not asked to cancel: ray.shutdown() below ends the running cells
        # with the job. A forced ray.cancel() of a cell whose result is just coming in races
        # in Ray's task manager (a failed check that ends this process with status 1).
        bar.write(f'prospective-sweep: interrupted ({report.stopped_by}); {len(inflight)} '
                  'running cells stopped, every finished cell kept', file=sys.stderr)
    finally:
        ignore_stops()  # the table and Ray's end are not cut short by a late signal
        store.write_table()
        bar.close()
        if started_here:
            _stop_ray(ray, before)
        for s, handler in handlers.items():
            signal.signal(s, handler)
    report.wall_s = time.perf_counter() - t0
    return report


def _start_ray(ray: ModuleType, address: str | None, workers: int | None) -> None:
    quiet = {'logging_level': logging.WARNING, 'log_to_driver': False}
    try:
        if address:
            _check_reachable(address)
            ray.init(address=address, **quiet)
        else:
            ray.init(address='local', num_cpus=workers or os.cpu_count() or 1,
                     include_dashboard=False, object_store_memory=OBJECT_STORE_BYTES, **quiet)
    except SystemExit as exc:  # Ray's own SIGTERM handler, while Ray was starting
        if exc.code == signal.SIGTERM:
            ignore_stops()
            raise Terminated() from None
        raise


def _children() -> dict[int, psutil.Process]:
    return {p.pid: p for p in psutil.Process().children(recursive=True)}


def _stop_ray(ray: ModuleType, before: dict[int, psutil.Process]) -> None:
    """``ray.shutdown()``, then wait until every process that Ray started below this one (those
    not there ``before`` it started) has ended: its workers end on their own once the raylet is
    gone, which on a loaded machine once took more than 30 s. Any still there after
    ``STOP_WAIT_S`` are killed (by pid) and named."""
    started = [p for pid, p in _children().items()
               if pid not in before or before[pid].create_time() != p.create_time()]
    ray.shutdown(wait_for_processes=True)
    _, left = psutil.wait_procs(started, timeout=STOP_WAIT_S)
    for p in left:
        try:
            name = ' '.join(p.cmdline())[:80]
            p.kill()
        except psutil.Error:
            continue
        print(f'prospective-sweep: killed {p.pid} ({name}): still running '
              f'{STOP_WAIT_S:.0f} s after Ray was stopped', file=sys.stderr)
    psutil.wait_procs(left, timeout=5)


def _check_reachable(address: str) -> None:
    """A ``HOST:PORT`` address that nothing answers at is refused at once (Ray itself would
    retry for minutes); other forms (``auto``, ``ray://...``) are Ray's to resolve."""
    host, sep, port = address.rpartition(':')
    if not sep or not host or not port.isdigit() or '/' in host:
        return
    try:
        socket.create_connection((host.strip('[]'), int(port)), timeout=5).close()
    except OSError as exc:
        raise ConnectionError(f'no Ray head answers at {address} ({exc.strerror or exc}); '
                              'start one with ray start --head') from None


def _heaviest_first(cell: Cell) -> tuple:
    """Cells that follow a curriculum (prospective) cost the most per episode, then maps with
    more doors; the heaviest start first so that the last cells to finish are short ones."""
    return (not cell.follows_curriculum, -cell.map.doors, -cell.episodes,
            cell.map.name, cell.method, cell.trial)


def other_code_warning(cell: Cell, doc: dict, code: str, named: set) -> str | None:
    """The warning for a cell that a worker with other code ran (another version of the
    package or its libraries on a node of the cluster), once per host and code (``named``
    keeps those already named); None for the driver's code or a cell that never ran."""
    where = (doc.get('host'), doc.get('code'))
    if where[1] in (None, code) or where in named:
        return None
    named.add(where)
    return (f'prospective-sweep: warning: {cell.label} ran on {where[0]} with other code '
            f'({where[1]}, not {code}): install the same package and libraries on every node; '
            'its row names the code that ran it, and the next run runs it again (unless '
            '--reuse-any-code)')


def _result(ray: ModuleType, ref: object) -> dict:
    """The cell's document, or a failed one naming Ray's error (a worker that died more often
    than the retries allow, a task that raised outside the learner)."""
    try:
        doc = ray.get(ref)
    except ray.exceptions.RayTaskError as exc:  # the task raised: name what it raised
        cause = exc.cause if exc.cause is not None else exc
        return failed(f'{type(cause).__name__}: {cause}', traceback=str(exc))
    except ray.exceptions.RayError as exc:
        lines = str(exc).strip().splitlines()
        return failed(f'{type(exc).__name__}: {lines[0] if lines else ""}', traceback=str(exc))
    if not isinstance(doc, dict) or doc.get('status') not in ('ok', 'failed'):
        return failed(f'the cell returned {type(doc).__name__}, not a cell document')
    return doc


if __name__ == '__main__':
    sys.exit(main())
