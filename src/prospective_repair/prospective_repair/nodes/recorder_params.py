"""The recorder's parameters (``recorder --help``, README *Recording*), its name and
description: the one definition ``recorder`` declares.
"""

from __future__ import annotations

from .cpus import CPUS_PARAM
from .params import Param
from ..bag import PROJECT_TOPICS
from ..bag.writer import COMPRESSIONS, DEFAULT_CHUNK_SIZE

NODE_NAME = 'recorder'
DESCRIPTION = ("Records the project's topics to an MCAP bag in the rosbag2 layout "
               '(bags/<run_id>.mcap); SIGINT or SIGTERM finishes the bag.')

PARAMS = [
    Param('output', '', "bag file to write; '' = <bags_dir>/<run_id>.mcap"),
    Param('bags_dir', '', "folder for the bag when output is ''; '' = the checkout's bags/ "
          '(else ./bags)'),
    Param('run_id', '', "the run this bag records (in its metadata) and its name when output "
          "is ''; '' = run_YYYY_MM_DD-HH_MM_SS"),
    Param('part', 0, 'which file of the run this is (0 = the first; run_stack.sh counts up '
          'when it restarts a recorder)', 0, 10 ** 6),
    Param('topics', ','.join(PROJECT_TOPICS),
          'comma-separated topics to record, relative names, any of: '
          + ', '.join(PROJECT_TOPICS)),
    Param('chunk_size', DEFAULT_CHUNK_SIZE,
          'bytes of (uncompressed) messages per chunk; a SIGKILL loses at most one chunk',
          1024, 2 ** 30),
    Param('compression', 'zstd', 'chunk compression: ' + ', '.join(COMPRESSIONS)),
    Param('flush_period', 1.0, 'seconds after which a chunk that is not full is written anyway '
          '(0 = only full chunks); with chunk_size it bounds what a SIGKILL loses', 0.0, None),
    Param('queue_depth', 0, 'messages each subscription queues between two takes: 0 = KEEP_ALL '
          "(nothing dropped by the recorder's side), N = KEEP_LAST N", 0, 10 ** 6),
    Param('max_queue_mb', 256.0, 'MiB of messages taken but not yet written (the disk is behind) '
          'before the recorder stops taking until it catches up (the middleware then keeps '
          'them)', 1.0, None),
    Param('poll_period', 0.005, 'seconds between two takes of what the subscriptions hold',
          0.0005, 0.1),
    Param('overwrite', False, 'replace an existing bag file (false: refuse to start)'),
    Param('drain_time', 0.3, 'after SIGINT/SIGTERM, stop once no message came for this long '
          '(s)', 0.0, 10.0),
    Param('log_period', 10.0, 'seconds between progress lines (0 = none)', 0.0, None,
          read_only=False),
    Param('ready_topics', '', "comma-separated recorded topics that must each have a "
          "publisher before the recorder logs 'ready: ...' (once); run_stack.sh waits for that "
          "line before it starts the teacher, so the run's first messages reach the bag; '' = "
          'no such line'),
    CPUS_PARAM,
]


def all_params() -> list[Param]:
    return list(PARAMS)
