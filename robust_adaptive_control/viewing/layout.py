"""
The Foxglove layout of the view: a 3D panel of ``/view/scene`` and plots of ``/view/signals``.

Built with the Foxglove SDK's layout classes (``foxglove.layouts``) and shipped as JSON in
``layouts/view_layout.json`` (installed into ``share/robust_adaptive_control/layouts/``); the
same layout opens the live server (``viewer``, ``demo --view``) and a bag's view file
(``view_bag``), whose channels are the same. Two tabs: the arm (scene seen from above, tip
error, torques, passive joint, estimates, loop) and the joint (scene, angle against the
reference model, error, torque, gains, loop). Regenerate the file after a change::

    .venv/bin/python -m robust_adaptive_control.viewing.layout --write layouts/view_layout.json

``test/test_layout.py`` fails when the file and this module disagree.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys

import foxglove.layouts as fl
from robust_adaptive_control.viewing.foxglove_scene import FRAME_ID
from robust_adaptive_control.viewing.foxglove_scene import SCENE_TOPIC
from robust_adaptive_control.viewing.foxglove_scene import SIGNALS_TOPIC

LAYOUT_FILE = 'layouts/view_layout.json'
ARM_JOINTS = ('joint1', 'joint2')  # the actuated joints of the default arm
PASSIVE_JOINT = 'joint3'
THETA = tuple(f'theta_hat_{i}' for i in range(5))


def _plot(title: str, series: list[tuple[str, str]]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f'{SIGNALS_TOPIC}.{path}', label=label, enabled=True,
                             timestamp_method='receiveTime') for path, label in series],
        show_legend=True, legend_display='top'))


def _scene(distance: float) -> fl.ThreeDeePanel:
    """Return the 3D panel, seen from straight above the base, orthographic."""
    camera = fl.ThreeDeeCameraState(distance=distance, perspective=False, phi=0.0,
                                    target=(0.0, 0.0, 0.0), theta_offset=0.0)
    return fl.ThreeDeePanel(title='arm from above', config=fl.ThreeDeeConfig(
        camera_state=camera, follow_tf=FRAME_ID, fixed_frame=FRAME_ID,
        topics={SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))


def _column(panels: list) -> fl.SplitContainer:
    return fl.SplitContainer(direction='column',
                             items=[fl.SplitItem(content=p) for p in panels])


def _loop() -> fl.PlotPanel:
    return _plot('loop at the plant', [('latency_p99_ms', 'latency p99 (ms)'),
                                       ('latency_p50_ms', 'latency p50 (ms)'),
                                       ('missed_pct', 'missed (%)')])


def build_layout() -> fl.Layout:
    """Return the view's layout."""
    arm = fl.SplitContainer(direction='row', items=[
        fl.SplitItem(proportion=1.2, content=_scene(2.0)),
        fl.SplitItem(content=_column([
            _plot('tip error', [('tip_error', '|p - p_d| (m)')]),
            _plot('torques', [(f'torque.{j}', f'{j} (N m)') for j in ARM_JOINTS]),
            _plot('passive joint', [(f'passive_angle.{PASSIVE_JOINT}', 'angle (rad)'),
                                    (f'passive_rate.{PASSIVE_JOINT}', 'rate (rad/s)')]),
        ])),
        fl.SplitItem(content=_column([
            _plot('estimates', [(f'estimates.{n}', n) for n in (*THETA, 'rho')]),
            _loop(),
        ])),
    ])
    joint = fl.SplitContainer(direction='row', items=[
        fl.SplitItem(content=_scene(1.5)),
        fl.SplitItem(content=_column([
            _plot('joint and reference model', [('angle', 'q (rad)'),
                                                ('model_angle', 'model (rad)')]),
            _plot('error', [('error', 'e (rad)')]),
            _plot('torque', [('torque.joint1', 'u (N m)')]),
        ])),
        fl.SplitItem(content=_column([
            _plot('gains', [(f'estimates.{k}', k) for k in ('k0', 'k1', 'k2')]),
            _loop(),
        ])),
    ])
    return fl.Layout(content=fl.TabContainer(tabs=[
        fl.TabItem(title='arm', content=arm), fl.TabItem(title='joint', content=joint)]))


def layout_json() -> str:
    """Return the layout as the JSON text of the shipped file (indented, one final newline)."""
    return json.dumps(json.loads(build_layout().to_json()), indent=2) + '\n'


def main(argv: list[str] | None = None) -> int:
    """Print the layout JSON, or write it with ``--write FILE``."""
    parser = argparse.ArgumentParser(description='Print or write the Foxglove layout.')
    parser.add_argument('--write', type=Path, metavar='FILE')
    args = parser.parse_args(argv)
    text = layout_json()
    if args.write is None:
        sys.stdout.write(text)
    else:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text(text, encoding='utf-8')
    return 0


if __name__ == '__main__':
    sys.exit(main())
