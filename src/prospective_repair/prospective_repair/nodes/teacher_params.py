"""The teacher's parameters (``teacher --help``, README *Parameters*), its name and description:
the one definition ``teacher`` declares.
"""

from __future__ import annotations

from .cpus import CPUS_PARAM
from .params import Param

NODE_NAME = 'teacher'
DESCRIPTION = ('The teacher: sends each episode its curriculum command and advances the stage '
               'when the episode statistics say the stage has settled.')

PARAMS = [
    Param('map_file', '', "map text file (for its doors); '' = the shipped paper map"),
    Param('curriculum_file', '', "curriculum YAML; '' = derived from the map "
          '(config/curriculum/derived.yaml)'),
    Param('seed', 0, 'root seed; random stages draw doors from its trial stream DOORS', 0, None),
    Param('trial', 0, 'trial index of the seed streams', 0, None),
    Param('episodes', 0, "episode budget; 0 = the curriculum's 'episodes'", 0, None),
    Param('exit_when_done', True, 'exit once the budget is spent (false: keep running, idle)'),
    Param('out_dir', '', "folder for teacher.json at the end; '' = none"),
    Param('log_period', 10.0, 'seconds between progress lines (0 = none)', 0.0, None,
          read_only=False),
    Param('report_timeout', 10.0, "seconds to wait for the learner's report of an episode "
          'whose statistics are in; then the episode is recorded without learner events (a '
          'learner killed between its last step and its report), with a warning', 0.1, None,
          read_only=False),
    Param('command_topic', 'command', 'curriculum commands out (Int32MultiArray, latched)'),
    Param('stats_topic', 'episode_stats', 'per-episode statistics in (String, JSON)'),
    Param('events_topic', 'learner_events', 'learner event reports in (String, JSON, one per '
          'episode)'),
    Param('status_topic', 'curriculum_status', 'current stage out (String, JSON, latched)'),
    Param('wait_for_subscriber', '', "a node (e.g. recorder_tap, the recorder's) that must "
          'subscribe to command and curriculum_status before the first command goes out, so '
          "that it gets all of them even from a short run (a late match after the teacher's "
          "exit gets nothing); '' = no wait"),
    Param('checkpoint_path', '', "journal of the decided episodes (one line each, appended "
          "before the next command goes out) to resume from; '' = none"),
    Param('resume', False, 'rebuild stage, episode and history from checkpoint_path and go on '
          'from there (refuse to start if it is unusable); false: start a new journal'),
    CPUS_PARAM,
]


def all_params() -> list[Param]:
    return list(PARAMS)
