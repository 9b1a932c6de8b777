"""``python -m prospective_repair.cli.run_summary``: the bookkeeping of ``run_stack.sh``.

- ``fault FAULTS_JSON BESIDE_BAG NODE PID REASON NOTICED_NS RESTARTED_NS NEW_PID NEW_PART``
  appends one fault to the run's fault log (``--out/faults.json`` and, when a bag is recorded,
  ``NAME.faults.json`` beside it, where ``bag.reader.open_run`` finds it), atomically.
- ``summary OUT WALL_S BAG REC_OK`` prints the end of the run's summary: the contingencies, the
  transport counters, every fault with what it cost (the episode a simulator restart repeated
  and the steps made again, the learner's checkpoint it resumed from, the episodes a teacher
  replayed, the messages lost in each fault's window, from the bag's completeness check, read
  from ``OUT/bag_summary.json`` when ``prospective-analyze`` wrote it, else made here), and
  whether the bag is complete. Exit code 0 when the budget was spent and the bag misses nothing
  outside the reported fault windows.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import re
import sys

from ..core.results import write_json


def add_fault(path: str, beside: str, node: str, pid: str, reason: str, noticed: str,
              restarted: str, new_pid: str, new_part: str) -> None:
    doc = json.loads(Path(path).read_text()) if os.path.exists(path) else {'faults': []}
    doc['faults'].append({
        'index': len(doc['faults']) + 1, 'node': node, 'pid': int(pid), 'reason': reason,
        'noticed_ns': int(noticed), 'restarted_ns': int(restarted) if restarted else None,
        'new_pid': int(new_pid) if new_pid else None, 'new_part': new_part or None})
    for p in filter(None, (path, beside)):
        write_json(p, doc)


def _search(pattern: str, path: Path):
    try:
        return re.search(pattern, path.read_text(errors='replace'))
    except OSError:
        return None


def _log(out: Path, short: str, k: int) -> Path:
    return out / (f'{short}.log' if k == 0 else f'{short}.{k}.log')


def fault_costs(out: Path, faults: list[dict], rep: dict | None) -> list[str]:
    """One line per fault: what happened and what it cost."""
    lines = []
    life: dict[str, int] = {}
    sim_restarts = list((rep or {}).get('restarts', []))
    for f in faults:
        node, k = f['node'], life.get(f['node'], 0) + 1
        life[node] = k
        cost = []
        if f.get('new_pid') is None:
            cost.append('not restarted, the run stopped')
        elif node == 'gridworld_sim':
            m = _search(r'resumed from \S+: the last observation was seq (\d+); episode (\d+) '
                        r'starts (again|next)', _log(out, 'sim', k))
            if m is None:
                cost.append('its successor did not resume (see its log)')
            elif m.group(3) == 'again':
                r = sim_restarts.pop(0) if sim_restarts else None
                made = f'{r["repeated_steps"]} steps made again' if r else 'steps made again'
                cost.append(f'episode {m.group(2)} repeated from step 0 ({made}), from seq '
                            f'{int(m.group(1)) + 1} on')
            else:
                cost.append(f'no episode repeated (it died between episodes), from seq '
                            f'{int(m.group(1)) + 1} on')
        elif node == 'learner':
            m = _search(r'resumed from \S+: episode (\d+), stage (\d+), mode (\w+), (\d+) '
                        r'contingencies', _log(out, 'learner', k))
            cost.append(f'resumed from its checkpoint at its episode {m.group(1)} (mode '
                        f'{m.group(3)}, {m.group(4)} contingencies): what it learned after that '
                        'checkpoint is lost' if m else
                        'no checkpoint yet: it started from scratch')
        elif node == 'teacher':
            m = _search(r'resumed from \S+: (\d+) episodes replayed', _log(out, 'teacher', k))
            cost.append(f'{m.group(1)} episodes replayed from its checkpoint, none repeated'
                        if m else 'its successor did not resume (see its log)')
        elif node == 'recorder':
            cost.append(f'the recording goes on in {f.get("new_part")}')
        if rep is not None:
            cost.append('lost in its window: ' + (', '.join(_lost_by(rep, f)) or 'nothing'))
        lines.append(f'  #{f["index"]} {node} (pid {f["pid"]}) {f["reason"]}; '
                     + '; '.join(cost))
    return lines


def _lost_by(rep: dict, f: dict) -> list[str]:
    """The bag's missing ranges the completeness check put down to fault ``f``."""
    out = []
    for topic, t in rep['topics'].items():
        n, rs = 0, []
        for e in t['explained']:
            why = e['fault']
            if f['node'] == 'recorder':
                mine = bool(f.get('new_part')) and why.endswith(str(f['new_part']))
            elif f['node'] == 'gridworld_sim':
                mine = why.startswith('simulator')
            else:
                mine = why.endswith(f'(fault {f["index"]})')
            if mine:
                n += e['count']
                a, b = e['range']
                rs.append(str(a) if a == b else f'{a}..{b}')
        if n:
            out.append(f'/{topic} {n} ({t["unit"]} {", ".join(rs[:4])})')
    return out


def summary(out: Path, wall: float, bag: str, rec_ok: bool) -> int:
    t = json.loads((out / 'teacher.json').read_text())
    sim = json.loads((out / 'sim.json').read_text()) if (out / 'sim.json').exists() else {}
    lr = json.loads((out / 'learner.json').read_text()) if (out / 'learner.json').exists() \
        else {}
    faults = json.loads((out / 'faults.json').read_text())['faults'] \
        if (out / 'faults.json').exists() else []
    conts = (lr.get('summary') or {}).get('contingencies', [])
    print(f'contingencies: {len(conts)}' + ''.join(
        f"\n  #{c['index']}: trigger {c['trigger']} rejects {c['reject_value']}, measured "
        f"{c['measured_steps']} steps to restore" for c in conts))
    lives = ' (of the last simulator and learner)' if faults else ''
    print(f"transport{lives}: {sim.get('steps', '?')} steps, {lr.get('observations', '?')} "
          f"observations, sequence gaps {lr.get('gaps', '?')} "
          f"({lr.get('missing_observations', '?')} missing), repeats "
          f"{lr.get('duplicates', '?')}, re-sent {sim.get('resent_observations', '?')}")
    rep = None
    analysis = out / 'bag_summary.json'  # prospective-analyze's, when run_stack.sh ran it
    if bag and rec_ok and analysis.exists():
        rep = json.loads(analysis.read_text()).get('completeness')
    elif bag and rec_ok:
        from ..bag import BagError
        from ..bag.completeness import check_run
        from ..bag.reader import open_run
        try:
            rep = check_run(open_run(bag))
        except BagError as exc:
            print(f'bag: cannot be read: {exc}')
    print(f'faults: {len(faults)}' + ('' if faults else ' (no node died)'))
    for line in fault_costs(out, faults, rep):
        print(line)
    if t['counts'].get('missing_reports'):
        print(f"  the teacher recorded {t['counts']['missing_reports']} episode(s) without the "
              "learner's report (report_timeout)")
    if rep is not None:
        if rep['complete']:
            print(f"bag complete: yes, every observation (seq 0..{rep['last_seq']}), action, "
                  f"command, episode_stats and learner_events of {rep['episodes']} episodes"
                  + (f" in {rep['parts']} files" if rep['parts'] > 1 else ''))
        else:
            print(f"bag complete: NO, {rep['missing']} messages missing"
                  + (f", {rep['unexplained']} of them outside the reported fault windows"
                     if rep['unexplained'] else ', all in the reported fault windows'))
    elif bag and not rec_ok:
        print('bag complete: unknown (the recorder did not finish it)')
    print(f"wall time {wall:.1f} s for {t['agent_steps']} agent steps "
          f"({t['agent_steps'] / max(wall, 1e-9):.0f} steps/s overall); results in {out}")
    ok = t['episodes'] == t['budget'] and (lr.get('gaps', 1) == 0 or bool(faults))
    ok = ok and (rep is None or rep['unexplained'] == 0) and rec_ok
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ['fault'] and len(args) == 10:
        add_fault(*args[1:])
        return 0
    if args[:1] == ['summary'] and len(args) == 5:
        return summary(Path(args[1]), float(args[2]), args[3], args[4] == '1')
    print('usage: run_summary fault FAULTS BESIDE NODE PID REASON NOTICED RESTARTED NEW_PID '
          'NEW_PART | summary OUT WALL BAG REC_OK', file=sys.stderr)
    return 2


if __name__ == '__main__':
    raise SystemExit(main())
