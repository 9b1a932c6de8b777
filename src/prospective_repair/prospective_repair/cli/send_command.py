"""``send_command``: publish one curriculum command by hand (``ros2 topic pub`` is not installed
here).

The simulator applies it at the next episode start (``episode`` -1) and keeps it while no newer
command comes (with ``wait_for_command`` false it reuses it for every episode). Examples::

    send_command --closed 1 3               # doors 1 and 3 closed, buttons live, stage 0
    send_command --closed none --buttons inert
    send_command --stage-name close_door_2 --curriculum config/curriculum/paper.yaml \\
                 --map config/maps/paper_30x30.txt

It waits for a subscriber on the topic, publishes with the simulator's QoS (reliable,
transient local), waits until the message is acknowledged and exits: 0 when delivered, 1 when no
subscriber showed up within ``--timeout``, 2 on a bad argument.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from . import quiet_on_closed_stdout
from ..core.config import ConfigError
from ..core.gridmap import DOOR_CHARS, load_map, MapError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='send_command', description='Publish one curriculum command to gridworld_sim.',
        epilog='The command is applied at the next episode start.')
    p.add_argument('--closed', nargs='+', default=None, metavar='DOOR',
                   help="door digits closed at the episode start, or 'none' (default: none, "
                        "or the stage's doors with --stage-name)")
    p.add_argument('--stage', type=int, default=None,
                   help="stage index reported to the learner (default 0, or --stage-name's)")
    p.add_argument('--stage-name', default=None,
                   help='a stage of --curriculum: its index, closed doors and buttons')
    p.add_argument('--curriculum', default=None,
                   help='curriculum YAML for --stage-name (default: derived from --map)')
    p.add_argument('--map', default=None,
                   help='map file: check the doors exist (needed with --stage-name)')
    p.add_argument('--buttons', choices=('live', 'inert'), default=None,
                   help="whether buttons toggle doors (default live, or the stage's)")
    p.add_argument('--episode', type=int, default=-1,
                   help='episode the command is for (default -1: the next episode start)')
    p.add_argument('--topic', default='command', help="topic (default 'command')")
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 42 like the run scripts)')
    p.add_argument('--timeout', type=float, default=10.0,
                   help='seconds to wait for a subscriber and the acknowledgement (default 10)')
    return p


def resolve(args: argparse.Namespace) -> tuple[int, int, bool, list[int]]:
    """(episode, stage, buttons live, closed door digits) from the arguments; raises
    ValueError, ConfigError or MapError on a bad one."""
    stage, live, closed = 0, True, []
    gmap = load_map(args.map) if args.map else None
    if args.stage_name is not None:
        if gmap is None:
            raise ValueError('--stage-name needs --map (and --curriculum, default: derived '
                             'from the map)')
        from ..core import paths
        from ..core.curriculum import load_curriculum
        cur = load_curriculum(args.curriculum or paths.default_curriculum(), gmap)
        names = [s.name for s in cur.stages]
        if args.stage_name not in names:
            raise ValueError(f'unknown stage {args.stage_name!r} (stages: {", ".join(names)})')
        stage = names.index(args.stage_name)
        st = cur.stages[stage]
        if st.p_closed is not None and args.closed is None:
            raise ValueError(f'stage {st.name} draws its doors per episode (p_closed '
                             f'{st.p_closed}); give the doors with --closed')
        live = st.buttons_live
        closed = [int(gmap.door_labels[k]) for k in st.closed]
    if args.stage is not None:
        if args.stage < 0:
            raise ValueError(f'--stage must be >= 0, got {args.stage}')
        stage = args.stage
    if args.buttons is not None:
        live = args.buttons == 'live'
    if args.closed is not None:
        if args.closed == ['none']:
            closed = []
        else:
            closed = []
            for d in args.closed:
                if len(d) != 1 or d not in DOOR_CHARS:
                    raise ValueError(f'--closed: {d!r} is not a door digit 1..9')
                if gmap is not None and d not in gmap.door_labels:
                    raise ValueError(f'--closed: door {d} is not on map {gmap.name} (doors: '
                                     f'{", ".join(gmap.door_labels) or "none"})')
                if int(d) in closed:
                    raise ValueError(f'--closed: door {d} given twice')
                closed.append(int(d))
    if args.episode < -1:
        raise ValueError(f'--episode must be -1 or >= 0, got {args.episode}')
    return args.episode, stage, live, closed


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        episode, stage, live, closed = resolve(args)
    except (ValueError, ConfigError, MapError) as exc:
        print(f'send_command: error: {exc}', file=sys.stderr)
        return 2
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    domain = args.domain_id if args.domain_id is not None else int(
        os.environ.get('ROS_DOMAIN_ID', '42'))

    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Int32MultiArray

    from ..nodes.messages import command_fields, encode_command, labelled_layout
    from ..nodes.qos import LATCHED_QOS

    rclpy.init(args=[], domain_id=domain)
    node = rclpy.create_node('send_command')
    try:
        pub = node.create_publisher(Int32MultiArray, args.topic, LATCHED_QOS)
        deadline = time.monotonic() + args.timeout
        while pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                print(f'send_command: no subscriber on {pub.topic_name!r} (ROS_DOMAIN_ID '
                      f'{domain}) within {args.timeout} s; is gridworld_sim running?',
                      file=sys.stderr)
                return 1
            time.sleep(0.05)
        msg = Int32MultiArray(layout=labelled_layout(command_fields(len(closed))),
                              data=encode_command(episode, stage, live, closed))
        pub.publish(msg)
        acked = pub.wait_for_all_acked(Duration(seconds=args.timeout))
        print(f'send_command: sent to {pub.topic_name} (domain {domain}): episode '
              f'{"next" if episode < 0 else episode}, stage {stage}, closed doors '
              f'{closed or "none"}, buttons {"live" if live else "inert"}'
              f'{"" if acked else " (not acknowledged in time)"}')
        return 0 if acked else 1
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
