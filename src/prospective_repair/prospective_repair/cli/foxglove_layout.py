"""``python -m prospective_repair.cli.foxglove_layout [--map F] [--out FILE]``: the Foxglove
layout of this project (``config/foxglove_layout.json``), built with ``foxglove.layouts``.

One layout serves a live run (``foxglove_view``) and a recorded bag alike, because both carry
the same topics under the same names and types:

- a 3D panel, seen from above: ``/map`` (walls), ``/world_markers`` (doors red closed / green
  open, buttons, start, goal, the robot, a status line with the stage, episode and step) and
  ``/policy_markers`` (pi's greedy moves, each contingency's zone and trigger);
- a plot of the reward per episode against the episode: live from ``foxglove_view``'s
  ``/learning_curve``; from a bag, through the layout's user script ``learning_curve``, which
  reads ``/episode_stats`` (a JSON string a plot cannot read directly);
- the current stage (``/curriculum_status``, the teacher's JSON) and the latest observation
  (``/observation``: the labelled percept array).

The panels are built with ``foxglove.layouts`` (typed panel configurations) and written in the
format of Foxglove's *Layouts > Import from file* (``import_format``). The camera is centred on
the map given (default: the paper map). The committed file is this module's output (a test
checks it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import foxglove.layouts as fl

from . import quiet_on_closed_stdout
from ..core import paths
from ..core.gridmap import load_map
from ..core.results import write_text

LIVE_CURVE = '/learning_curve'
SCRIPT_CURVE = '/foxglove_script/learning_curve'

# The user script that turns a bag's /episode_stats (std_msgs/String, JSON) into a learning
# curve point, the same fields as foxglove_view's /learning_curve.
LEARNING_CURVE_SCRIPT = f"""\
// prospective_repair: the learning curve of a recorded bag.
// /episode_stats is a std_msgs/String holding one JSON object per episode; a plot cannot read
// inside a string, so this script publishes its numbers as {SCRIPT_CURVE}.
import {{ Input }} from "./types.ts";

type Output = {{
  episode: number;
  reward: number;
  steps: number;
  success: boolean;
  stage: number;
  stage_name: string;
}};

export const inputs = ["/episode_stats"];
export const output = "{SCRIPT_CURVE}";

export default function script(event: Input<"/episode_stats">): Output | undefined {{
  let s;
  try {{
    s = JSON.parse(event.message.data);
  }} catch {{
    return undefined;
  }}
  return {{
    episode: s.episode,
    reward: s.reward,
    steps: s.steps,
    success: s.success,
    stage: s.stage,
    stage_name: s.stage_name ?? String(s.stage),
  }};
}}
"""


def build_layout(width: int, height: int) -> fl.Layout:
    """The layout, its 3D camera centred on a ``width`` x ``height`` map (1 m cells)."""
    scene = fl.ThreeDeePanel(
        title='grid world: map, doors, buttons, robot, policy',
        config=fl.ThreeDeeConfig(
            follow_tf='map',
            camera_state=fl.ThreeDeeCameraState(
                perspective=False, distance=1.6 * max(width, height), phi=0.0,
                theta_offset=0.0, target_offset=(width / 2, height / 2, 0.0)),
            topics={
                '/map': fl.BaseRendererRosOccupancyGridTopicSettings(
                    visible=True, color_mode='map', alpha=1.0),
                '/world_markers': fl.BaseRendererRosMarkerTopicSettings(visible=True),
                '/policy_markers': fl.BaseRendererRosMarkerTopicSettings(visible=True),
            },
        ),
    )
    curve = fl.PlotPanel(
        title='reward per episode',
        config=fl.PlotConfig(
            x_axis_val='custom', time_range='all', x_axis_label='episode',
            x_axis_path=fl.PlotXAxisPath(value=f'{LIVE_CURVE}.episode', enabled=True),
            y_axis_label='cumulative reward of the episode', show_legend=True,
            legend_display='top',
            paths=[
                fl.PlotSeries(value=f'{LIVE_CURVE}.reward', x_value_path=f'{LIVE_CURVE}.episode',
                              label='live (foxglove_view)', show_line=True),
                fl.PlotSeries(value=f'{SCRIPT_CURVE}.reward',
                              x_value_path=f'{SCRIPT_CURVE}.episode',
                              label='bag (/episode_stats)', show_line=True),
            ],
        ),
    )
    stage = fl.RawMessagesPanel(title='current stage (/curriculum_status)',
                                config=fl.RawMessagesConfig(topic_path='/curriculum_status.data'))
    observation = fl.RawMessagesPanel(
        title='latest observation (percepts)',
        config=fl.RawMessagesConfig(topic_path='/observation', expansion='all'))
    side = fl.SplitContainer(direction='column', items=[
        fl.SplitItem(proportion=2, content=curve),
        fl.SplitItem(proportion=1, content=stage),
        fl.SplitItem(proportion=1, content=observation),
    ])
    return fl.Layout(
        content=fl.SplitContainer(direction='row', items=[
            fl.SplitItem(proportion=3, content=scene),
            fl.SplitItem(proportion=2, content=side),
        ]),
        user_scripts={'learning_curve': fl.UserScript(name='learning_curve',
                                                      source_code=LEARNING_CURVE_SCRIPT)},
    )


# Panel type names of the import format where they differ from foxglove.layouts' names.
IMPORT_PANEL_TYPES = {'ThreeDee': '3D'}


def import_format(layout: dict) -> dict:
    """The layout in the format Foxglove's *Import from file* reads (and its *Export* writes;
    Lichtblick reads it too): panel configs by id (``Type!n``, the title as
    ``foxglovePanelTitle``), a binary split tree (``first``, ``second``, ``direction``,
    ``splitPercentage``), user scripts as ``userNodes``. ``layout`` is ``foxglove.layouts``'
    JSON, whose panel configs are the same objects."""
    config_by_id: dict[str, dict] = {}

    def panel(node: dict) -> str:
        kind = IMPORT_PANEL_TYPES.get(node['panelType'], node['panelType'])
        pid = f'{kind}!{len(config_by_id) + 1}'
        config = dict(node.get('config') or {})
        if node.get('title'):
            config['foxglovePanelTitle'] = node['title']
        config_by_id[pid] = config
        return pid

    def tree(node: dict):
        if node['type'] == 'panel':
            return panel(node)
        if node['type'] != 'split':
            raise ValueError(f'container {node["type"]!r} has no import-format equivalent')
        items = node['items']
        if len(items) == 1:
            return tree(items[0]['content'])
        head, rest = items[0], items[1:]
        total = sum(i['proportion'] for i in items)
        second = tree({'type': 'split', 'direction': node['direction'], 'items': rest})
        return {'first': tree(head['content']), 'second': second,
                'direction': node['direction'],
                'splitPercentage': round(100 * head['proportion'] / total, 2)}

    mosaic = tree(layout['content'])
    return {'configById': config_by_id, 'globalVariables': layout.get('variables') or {},
            'userNodes': layout.get('userScripts') or {}, 'playbackConfig': {'speed': 1.0},
            'layout': mosaic}


def layout_json(map_path: str | Path | None = None, fmt: str = 'import') -> str:
    """The layout as JSON text: ``import`` (default; what config/foxglove_layout.json holds) or
    ``sdk`` (``foxglove.layouts``' own form, e.g. for the SDK's notebook viewer)."""
    gmap = load_map(map_path or paths.default_map())
    doc = json.loads(build_layout(gmap.width, gmap.height).to_json())
    return json.dumps(import_format(doc) if fmt == 'import' else doc, indent=1) + '\n'


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='foxglove_layout', description=__doc__.splitlines()[0])
    p.add_argument('--map', default=None, help='centre the camera on this map (default: the '
                   'paper map)')
    p.add_argument('--format', choices=('import', 'sdk'), default='import',
                   help="import: Foxglove's Import-from-file format (default); sdk: "
                        "foxglove.layouts' form")
    p.add_argument('--out', default=None, help='write here (default: stdout)')
    args = p.parse_args(argv)
    text = layout_json(args.map, args.format)
    if args.out:
        write_text(args.out, text)
    else:
        print(text, end='')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
