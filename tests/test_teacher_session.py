"""TeacherSession without ROS: statistics and reports fed as messages, what it returns checked
(the join of both, repeats, the report timeout, stage changes, the end, the journal and its
replay)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from std_msgs.msg import Int32MultiArray, String

from prospective_repair.core.config import ConfigError
from prospective_repair.core.curriculum import parse_curriculum, Teacher
from prospective_repair.core.gridmap import parse_map
from prospective_repair.core.seeding import DOORS, stream
from prospective_repair.nodes.messages import decode_command
from prospective_repair.nodes.reports import json_msg
from prospective_repair.nodes.teacher_session import summary_table, TeacherJournal, TeacherSession

from conftest import TWO_DOOR_MAP
from ros_support import Log


GMAP = parse_map(TWO_DOOR_MAP, name='two_doors.txt')
CURRICULUM = {
    'name': 'tiny', 'episodes': 12,
    'advance': {'window': 2, 'success_rate': 0.9, 'max_improvement': 0.05, 'max_spread': 0.6},
    'defaults': {'min_episodes': 2, 'max_episodes': 3},
    'stages': [{'name': 'all_open', 'closed': [], 'buttons_live': False,
                'require_event': 'general_policy_acquired'},
               {'name': 'close_door_1', 'closed': [1]},
               {'name': 'random', 'p_closed': 0.5}],
}


class JournalLog(Log):
    def error(self, text: str) -> None:
        self.lines.append(('error', text))


def make(seed: int = 0, **kw) -> TeacherSession:
    log = JournalLog()
    s = TeacherSession(parse_curriculum(CURRICULUM, GMAP, 'tiny.yaml'), GMAP,
                       stream(seed, 0, DOORS), log, log, seed=seed, **kw)
    s.test_log = log
    return s


@pytest.fixture
def session():
    return make()


def stats(e: int, stage: int = 0, steps: int = 9, success: bool = True) -> String:
    return json_msg({'episode': e, 'stage': stage, 'steps': steps, 'reward': 1.0 - steps / 100,
                     'success': success})


def report(e: int, *events: str, stage: int = 0) -> String:
    return json_msg({'episode': e, 'events': [{'event': k, 'stage': stage} for k in events]})


def commands(out: list) -> list:
    return [decode_command(m, GMAP.door_labels, 3) for m in out
            if isinstance(m, Int32MultiArray)]


def run_episode(s: TeacherSession, *events: str) -> list:
    """Statistics and report of episode ``expected``, in the stage its command said."""
    e = s.expected
    out = s.on_stats(stats(e, int(s.stage[e])))
    return out + s.on_report(report(e, *events, stage=int(s.stage[e])))


def test_an_episode_is_decided_once_its_statistics_and_its_report_are_in(session):
    out = session.start()
    assert out[0]['episode'] == 0 and out[0]['stage_name'] == 'all_open'
    assert [(c.episode, c.stage, c.closed_doors) for c in commands(out)] == [(0, 0, ())]
    assert session.on_stats(stats(0)) == [] and session.expected == 0
    out = session.on_report(report(0, 'failure'))
    assert [c.episode for c in commands(out)] == [1] and session.expected == 1
    assert (session.steps[0], session.success[0], session.reward[0]) == (9, True, 0.91)
    # the other order: the report first (it waits), then the statistics
    assert session.on_report(report(1)) == [] and session.expected == 1
    assert [c.episode for c in commands(session.on_stats(stats(1)))] == [2]
    assert session.counts['events'] == 1 and session.events == [{'event': 'failure',
                                                                   'stage': 0}]


def test_reports_wait_for_their_episode_and_latched_copies_are_ignored(session):
    session.start()
    assert session.on_report(report(2)) == [] and 2 in session.reports
    run_episode(session)
    assert session.on_report(report(0, 'tree_learned')) == []  # already decided
    assert session.counts['events'] == 0
    run_episode(session)
    assert session.expected == 2 and commands(session.on_stats(stats(2)))[0].episode == 3


def test_a_repeat_of_the_last_statistics_gets_the_last_command_again(session):
    session.start()
    first = run_episode(session)
    assert session.on_stats(stats(0)) == first  # the simulator did not get command 1
    assert session.counts['duplicate_stats'] == 1
    assert session.on_stats(stats(3)) == [] and session.counts['missed_stats'] == 2
    assert session.on_stats(String(data='{nope')) == []
    assert session.on_report(String(data='[]')) == []
    assert [t for t, _ in session.test_log.bad] == ['episode_stats', 'episode_stats',
                                                    'learner_events']
    assert session.expected == 1


def test_a_missing_report_is_given_up_after_report_timeout(session):
    session.start()
    session.on_stats(stats(0))
    t = session.t_pending
    assert session.report_overdue(t + 0.5, 1.0) is None
    assert session.missing() == "the learner's event report" and session.waited(t + 2) == 2
    out = session.report_overdue(t + 2.0, 1.0)
    assert [c.episode for c in commands(out)] == [1]
    assert session.counts['missing_reports'] == 1 and session.expected == 1
    assert any('no learner report' in line for _, line in session.test_log.lines)
    assert session.report_overdue(t + 9.0, 1.0) is None  # nothing pending
    assert session.missing() == "the simulator's episode_stats"


def test_stages_advance_as_the_batch_teacher_does_and_the_run_ends_at_the_budget(session):
    reference = Teacher(session.curriculum, GMAP.n_doors, stream(0, 0, DOORS))
    session.start()
    statuses = []
    for e in range(session.budget):
        events = ('general_policy_acquired',) if e == 1 else ()
        ref_mask, _ = reference.episode_config()
        assert session.masks[e] == ref_mask and session.stage[e] == reference.stage_index
        out = run_episode(session, *events)
        reference.record(9, True, events)
        statuses += [m for m in out if isinstance(m, dict)]
    assert session.teacher.stage_starts == reference.stage_starts == [0, 3, 6]
    assert [m['stage_name'] for m in statuses] == ['close_door_1', 'random', 'random']
    assert session.finished and statuses[-1]['done'] and statuses[-1]['finished_curriculum']
    assert session.on_stats(stats(11)) == [] and session.counts['duplicate_stats'] == 1
    res = session.result('teacher', {})
    assert res['episodes'] == 12 and res['agent_steps'] == 108
    assert [(r['stage'], r['episodes']) for r in res['per_stage']] == [
        ('all_open', 3), ('close_door_1', 3), ('random', 6)]
    assert res['per_stage'][0]['events'] == {'general_policy_acquired': 1}
    assert 'curriculum finished' in summary_table(res)


def test_the_journal_replays_to_the_same_session(session):
    session.journal = []
    session.start()
    for e in range(5):
        run_episode(session, *(('general_policy_acquired',) if e == 1 else ()))
    blob = (json.dumps(session.journal_header()) + '\n').encode() + b''.join(session.journal)
    again = make()
    assert again.replay(blob, 'j') == len(blob)
    assert again.expected == 5 and again.teacher.stage_starts == session.teacher.stage_starts
    assert np.array_equal(again.masks[:5], session.masks[:5])
    assert again.events == session.events
    # the command of episode 5 again, with the doors the live teacher drew
    live = commands([session.last_command[1]])[0]
    assert commands(again.start())[0] == live
    # a last line cut short by a kill: dropped, that episode is decided again
    cut = make()
    assert cut.replay(blob[:-7], 'j') == len(blob) - len(session.journal[-1])
    assert cut.expected == 4 and cut.test_log.lines[-1][0] == 'warning'


@pytest.mark.parametrize('damage, says', [
    (lambda lines: [b'{}'] + lines[1:], 'line 1: not a teacher checkpoint header'),
    (lambda lines: lines[:1] + lines[2:], 'line 2: episode 1, expected 0'),
    (lambda lines: lines + [b'[1]'], 'line 4: not an episode record'),
    (lambda lines: [], 'j: empty'),
])
def test_an_unusable_journal_is_refused_naming_the_line(session, damage, says):
    session.journal = []
    session.start()
    run_episode(session)
    run_episode(session)
    lines = [json.dumps(session.journal_header()).encode()] + [x.rstrip(b'\n')
                                                              for x in session.journal]
    bad = damage(lines)
    blob = b''.join(x + b'\n' for x in bad)
    with pytest.raises(ConfigError, match=says):
        make().replay(blob, 'j')


def test_a_journal_of_another_seed_is_refused(session):
    header = json.dumps(session.journal_header()).encode() + b'\n'
    with pytest.raises(ConfigError, match='line 1: seed is 0, this teacher has 3'):
        make(seed=3).replay(header, 'j')


def test_the_journal_file_goes_on_after_a_cut_line(session, tmp_path):
    path = str(tmp_path / 'sub' / 'teacher.ckpt')
    session.journal = TeacherJournal.start(path, session, session.test_log)
    session.start()
    run_episode(session)
    run_episode(session)
    session.journal.close()
    with open(path, 'ab') as fh:
        fh.write(b'{"e":2,"ste')  # the kill came while this line was written
    again = make()
    again.journal = TeacherJournal.resume(path, again, again.test_log)
    assert again.resumed == {'checkpoint': path, 'episodes': 2, 'cut_line': True, 'stage': 0}
    again.start()
    run_episode(again)
    again.journal.close()
    lines = open(path, 'rb').read().split(b'\n')
    assert len(lines) == 5 and lines[-1] == b'' and json.loads(lines[3])['e'] == 2
    with pytest.raises(ConfigError, match='no such file'):
        TeacherJournal.resume(str(tmp_path / 'none'), make(), session.test_log)
