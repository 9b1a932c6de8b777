"""``python -m prospective_repair.cli.ros_graph [--out PNG]``: the picture of the ROS 2 node and
topic graph (``docs/figures/ros_graph.png``), drawn with matplotlib from ``GRAPH``.

``GRAPH`` says which node publishes and subscribes to which topic (relative names, the nodes'
defaults). ``tests/test_foxglove_view.py`` compares it with the graph of a running stack, as rclpy
reports it, and with the recorder's topic list, so the picture cannot drift from the code.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from . import quiet_on_closed_stdout

# node -> (publishes, subscribes); the recorder's topics are bag.PROJECT_TOPICS.
GRAPH: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    'teacher': (('command', 'curriculum_status'), ('episode_stats', 'learner_events')),
    'gridworld_sim': (('observation', 'episode_stats', 'map', 'world_markers',
                       'observation_sampled'), ('action', 'command')),
    'learner': (('action', 'learner_events', 'policy_markers'), ('observation',)),
    'recorder': ((), ('observation', 'action', 'command', 'episode_stats', 'learner_events',
                      'curriculum_status', 'map', 'world_markers', 'policy_markers')),
    'foxglove_view': ((), ('map', 'world_markers', 'policy_markers', 'curriculum_status',
                           'observation_sampled', 'episode_stats')),
}
TOPIC_TYPES = {
    'command': 'Int32MultiArray', 'curriculum_status': 'String (JSON)',
    'episode_stats': 'String (JSON)', 'learner_events': 'String (JSON)',
    'map': 'OccupancyGrid', 'world_markers': 'MarkerArray', 'policy_markers': 'MarkerArray',
    'observation_sampled': 'Float64MultiArray', 'observation': 'Float64MultiArray',
    'action': 'Int32MultiArray',
}
LOCKSTEP = ('observation', 'action')

# Where things sit: the three stack nodes on the left, the topics in the middle, the recorder
# and the live view on the right (x, y in axis units).
_NODE_XY = {'teacher': (0.0, 8.6), 'gridworld_sim': (0.0, 5.0), 'learner': (0.0, 1.2),
            'recorder': (9.0, 7.0), 'foxglove_view': (9.0, 3.0)}
_TOPIC_ORDER = ('command', 'curriculum_status', 'episode_stats', 'learner_events', 'map',
                'world_markers', 'policy_markers', 'observation_sampled', 'observation', 'action')


def draw(png: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyBboxPatch

    from ..core.plots import _save

    fig, ax = plt.subplots(figsize=(11, 7.2))
    ax.set_xlim(-2.0, 11.0)
    ax.set_ylim(-0.9, 10.2)
    ax.axis('off')
    topic_xy = {t: (4.5, 9.6 - i * 1.0) for i, t in enumerate(_TOPIC_ORDER)}

    def arrow(a: tuple[float, float], b: tuple[float, float], color: str, style: str = '-',
              rad: float = 0.0, lw: float = 1.0) -> None:
        ax.annotate('', xy=b, xytext=a, arrowprops=dict(
            arrowstyle='-|>', color=color, lw=lw, ls=style, shrinkA=2, shrinkB=2,
            connectionstyle=f'arc3,rad={rad}', mutation_scale=9))

    for node, (pubs, subs) in GRAPH.items():
        nx, ny = _NODE_XY[node]
        left = nx < 4.5
        side = nx + 1.3 if left else nx - 1.3  # the node box's edge that faces the topics
        for t in pubs:  # publishers sit on the left: node edge -> topic's left edge
            tx, ty = topic_xy[t]
            lock = t in LOCKSTEP
            arrow((side, ny + 0.15), (tx - 0.85, ty), 'crimson' if lock else 'tab:blue',
                  lw=1.6 if lock else 1)
        for t in subs:
            tx, ty = topic_xy[t]
            lock = left and t in LOCKSTEP
            color = 'crimson' if lock else 'darkorange'
            if left:  # back from the topic's left edge, curving below the publish arrows
                arrow((tx - 0.85, ty - 0.12), (side, ny - 0.15), color, '--', -0.2,
                      1.6 if lock else 1)
            else:
                arrow((tx + 0.85, ty), (side, ny), color, '--', 0.0, 1)
    for node, (nx, ny) in _NODE_XY.items():
        ax.add_patch(FancyBboxPatch((nx - 1.25, ny - 0.42), 2.5, 0.84,
                                    boxstyle='round,pad=0.05', fc='#dde8f7', ec='#2a5599',
                                    lw=1.2, zorder=3))
        ax.text(nx, ny, node, ha='center', va='center', fontsize=10, fontweight='bold',
                zorder=4)
    for t, (tx, ty) in topic_xy.items():
        ax.text(tx, ty, f'{t}\n{TOPIC_TYPES[t]}', ha='center', va='center', fontsize=7.5,
                zorder=4, bbox=dict(boxstyle='round,pad=0.3', fc='#fff6df' if t not in LOCKSTEP
                                    else '#fde0e0', ec='0.5', lw=0.8))
    fx, fy = _NODE_XY['foxglove_view']
    ax.text(fx, fy - 1.3, 'WebSocket ws://127.0.0.1:PORT\n(Foxglove app)', ha='center',
            va='center', fontsize=8, color='0.3')
    ax.annotate('', xy=(fx, fy - 0.95), xytext=(fx, fy - 0.45),
                arrowprops=dict(arrowstyle='-|>', color='0.3'))
    rx, ry = _NODE_XY['recorder']
    ax.text(rx, ry - 1.05, 'MCAP bag (rosbag2 layout)\nbag_player replays it', ha='center',
            va='center', fontsize=8, color='0.3')
    ax.plot([], [], color='tab:blue', label='publishes')
    ax.plot([], [], color='darkorange', ls='--', label='subscribes')
    ax.plot([], [], color='crimson', lw=1.6, label='the lock step (one observation per action)')
    ax.legend(loc='lower center', bbox_to_anchor=(0.5, -0.04), ncol=3, fontsize=8,
              frameon=False)
    ax.set_title('The ROS 2 graph: nodes (boxes) and topics, all names relative', fontsize=11)
    _save(fig, png)


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='ros_graph', description=__doc__.splitlines()[0])
    p.add_argument('--out', type=Path, default=Path('docs/figures/ros_graph.png'))
    args = p.parse_args(argv)
    draw(args.out)
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
