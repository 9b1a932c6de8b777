"""The simulator's parameters (``gridworld_sim --help``, README *Parameters*), its name and
description: the one definition ``gridworld_sim`` declares.
"""

from __future__ import annotations

from .cpus import CPUS_PARAM
from .params import LEARNING_CONFIG_PARAM, learning_params, load_base_learning_config, Param
from .qos import LOCKSTEP_DEPTH, LOCKSTEP_DEPTH_PARAM_DOC

NODE_NAME = 'gridworld_sim'
DESCRIPTION = ('The grid-world simulator: publishes percepts on observation, one per action, '
               'and applies the curriculum command at each episode start.')

PARAMS = [
    Param('map_file', '', "map text file; '' = the shipped paper map"),
    Param('curriculum_file', '',
          "curriculum YAML; names the stages and bounds a command's stage index; '' = any "
          'stage index >= 0 is accepted'),
    Param('seed', 0, 'root seed; the indicator layout is its trial stream LAYOUT', 0, None),
    Param('trial', 0, 'trial index of the seed streams', 0, None),
    Param('wait_for_command', True,
          'true: each episode waits for its command (the teacher); false: episodes start with '
          'the last command, at first all doors open'),
    Param('buttons_live', False, 'whether buttons work before any command (wait_for_command '
          'false)'),
    Param('resend_timeout', 1.0, 'seconds without an answer before the last observation (or '
          'episode_stats) is re-sent', 0.01, None, read_only=False),
    Param('marker_rate', 10.0, 'world_markers per second at most (0 = never)', 0.0, None,
          read_only=False),
    Param('observation_sample_rate', 10.0, 'copies of the observation on '
          'observation_sample_topic per second at most (0 = never): for viewers such as '
          'foxglove_view, which then need not read the lock step', 0.0, None, read_only=False),
    Param('log_period', 10.0, 'seconds between progress lines (0 = none)', 0.0, None,
          read_only=False),
    Param('stop_after_steps', 0, 'exit after this many agent steps (0 = never; for benches)',
          0, None),
    Param('out_dir', '', "folder for sim.json (counters, speed) at exit; '' = none"),
    Param('frame_id', 'map', 'frame of the map and the markers'),
    Param('observation_topic', 'observation', 'percepts out (Float64MultiArray)'),
    Param('action_topic', 'action', 'actions in (Int32MultiArray)'),
    Param('command_topic', 'command', 'curriculum commands in (Int32MultiArray)'),
    Param('stats_topic', 'episode_stats', 'per-episode statistics out (String, JSON)'),
    Param('map_topic', 'map', 'the map out (OccupancyGrid, latched)'),
    Param('markers_topic', 'world_markers', 'doors, buttons, robot out (MarkerArray)'),
    Param('observation_sample_topic', 'observation_sampled',
          'observations out, at most observation_sample_rate a second (Float64MultiArray)'),
    Param('compiled_steps', True, 'make the world steps that do not end an episode in one '
          'compiled call (sim_lane): the same results, a fraction of the CPU; false = the '
          'Python path for every step'),
    Param('lockstep_depth', LOCKSTEP_DEPTH, LOCKSTEP_DEPTH_PARAM_DOC, 1, 10 ** 7),
    Param('wait_for_subscriber', '', "a node (e.g. recorder_tap, the recorder's) that must "
          'subscribe to observation and episode_stats before the first observation goes out, '
          "so that it misses none (run_stack.sh sets it when it records); '' = no wait"),
    Param('state_file', '', "file where the simulator keeps its place (seq, episode) for a "
          "restart with resume; '' = none"),
    Param('resume', False, 'go on from state_file: the next seq, the cut episode restarted '
          'from step 0 with its command (refuse to start if the file is unusable)'),
    CPUS_PARAM,
]
WORLD_SECTIONS = ('world',)


def all_params() -> list[Param]:
    base = load_base_learning_config('')
    return [*PARAMS, LEARNING_CONFIG_PARAM, *learning_params(base, WORLD_SECTIONS)]
