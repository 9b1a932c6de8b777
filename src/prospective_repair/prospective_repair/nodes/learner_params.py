"""The learner's parameters (``learner --help``, README *Parameters*), its name and
description: the one definition ``learner`` declares.
"""

from __future__ import annotations

from .cpus import CPUS_PARAM
from .params import LEARNING_CONFIG_PARAM, learning_params, load_base_learning_config, Param
from .qos import LOCKSTEP_DEPTH, LOCKSTEP_DEPTH_PARAM_DOC

NODE_NAME = 'learner'
DESCRIPTION = ('The prospective-repair learner: answers each observation (percepts only) with '
               'an action, and publishes its events and policy.')

PARAMS = [
    Param('seed', 0, 'root seed; Q initialisation and exploration use its trial stream AGENT',
          0, None),
    Param('trial', 0, 'trial index of the seed streams', 0, None),
    Param('out_dir', '', "folder for learner.json and learner_policy.npz at exit; '' = none"),
    Param('policy_marker_period', 2.0, 'seconds between policy_markers (0 = never)', 0.0, None,
          read_only=False),
    Param('log_period', 10.0, 'seconds between progress lines (0 = none)', 0.0, None,
          read_only=False),
    Param('idle_log_period', 5.0, 'log "waiting for the simulator" after this many seconds '
          'without an observation', 0.1, None, read_only=False),
    Param('frame_id', 'map', 'frame of the policy markers'),
    Param('observation_topic', 'observation', 'percepts in (Float64MultiArray)'),
    Param('action_topic', 'action', 'actions out (Int32MultiArray)'),
    Param('events_topic', 'learner_events', 'events out (String, JSON)'),
    Param('policy_topic', 'policy_markers', 'pi and contingencies out (MarkerArray, latched)'),
    Param('checkpoint_path', '', "learner checkpoint file, saved atomically (the one it "
          "replaces kept as <file>.prev); '' = no checkpoints"),
    Param('checkpoint_every', 0, 'save the checkpoint every this many episodes (after the '
          "episode's report) and at shutdown; 0 = only at shutdown", 0, None),
    Param('resume', False, 'start from checkpoint_path (or its .prev if it is truncated or '
          'corrupt); refuse to start (exit 2) if neither can be used'),
    Param('compiled_steps', True, "answer the hybrid policy's plain steps (every stage) with "
          'one compiled call (learner_lane): the same results, a fraction of the CPU; false = '
          'the Python path for every step'),
    Param('lockstep_depth', LOCKSTEP_DEPTH, LOCKSTEP_DEPTH_PARAM_DOC, 1, 10 ** 7),
    Param('wait_for_subscriber', '', "a node (e.g. recorder_tap, the recorder's) that must "
          'subscribe to action and learner_events before the first action goes out (until '
          "then observations are left unanswered; the simulator re-sends them); '' = no wait"),
    CPUS_PARAM,
]
LEARNING_SECTIONS = ('world', 'q_learning', 'repair')


def all_params() -> list[Param]:
    base = load_base_learning_config('')
    return [*PARAMS, LEARNING_CONFIG_PARAM,
            *learning_params(base, LEARNING_SECTIONS)]
