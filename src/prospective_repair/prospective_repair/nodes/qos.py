"""The QoS profiles of the project's topics, and why each is what it is.

The recorder subscribes with the durability of these profiles (``TOPIC_QOS``,
``recorder_qos``), so a topic's profile here is also what a bag of it says was offered.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Lock-step traffic: reliable, nothing kept for late joiners (a stale action must not replay).
LOCKSTEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
# What the lock-step publishers keep (gridworld_sim's observations, the learner's actions): a
# deep history, so that a reader that falls behind (the recorder, starved by other load or
# stopped for a moment) is repaired from it by the middleware instead of losing messages. The
# lock step itself never needs more than one; the memory is freed as the readers acknowledge.
# At the fastest measured rate (~17,000 steps/s) 100,000 messages are about 6 s of traffic; a
# reader that falls further behind loses the oldest, and its middleware reports them lost
# (the recorder logs that and the bag shows the gap). ``lockstep_depth`` overrides it.
LOCKSTEP_DEPTH = 100_000


def lockstep_pub_qos(depth: int = LOCKSTEP_DEPTH) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


LOCKSTEP_DEPTH_PARAM_DOC = ('history depth of this lock-step publisher: how far a reader (the '
                            'recorder) may fall behind before it loses messages')
# The last value is kept for late joiners: the map, markers, the teacher's latest command.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# The teacher's commands and status: latched with a deep history, so a recorder that matches
# the teacher late still receives every command sent so far (the start-up race of issue 5);
# the simulator ignores commands for episodes it has passed.
HISTORY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Low-rate reports (episode statistics): reliable, a deep queue.
REPORT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# The learner's per-episode event reports: as REPORT_QOS, and the last 1,000 are kept for a
# teacher that joins late or restarts (it needs the report of every episode it decides on) and
# for a recorder that restarts.
EVENTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)

# The durability each topic's publishers offer: a subscription asking for transient local would
# not match a volatile publisher, one asking for volatile would miss what a latched publisher
# sent before it joined.
TOPIC_QOS = {
    'observation': LOCKSTEP_QOS, 'action': LOCKSTEP_QOS,
    'command': LATCHED_QOS, 'episode_stats': REPORT_QOS,
    'learner_events': EVENTS_QOS, 'curriculum_status': LATCHED_QOS,
    'map': LATCHED_QOS, 'world_markers': LATCHED_QOS,
    'policy_markers': LATCHED_QOS,
}


def recorder_qos(topic: str, depth: int) -> QoSProfile:
    """The recorder's subscription to ``topic`` (relative name): reliable, KEEP_ALL (``depth``
    0: it never drops a message it has not handed over) or KEEP_LAST ``depth``, and of the
    durability of the topic's publishers."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST if depth else HistoryPolicy.KEEP_ALL,
                      depth=depth or 1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=TOPIC_QOS[topic].durability)
