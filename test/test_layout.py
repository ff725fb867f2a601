"""The shipped Foxglove layout: generated, installed, and naming only what the view sends."""

import json
from pathlib import Path

from robust_adaptive_control.control.cartesian import signal_names as cartesian_names
from robust_adaptive_control.control.mrac import SIGNAL_NAMES as MRAC_NAMES
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.viewing import signals
from robust_adaptive_control.viewing.foxglove_scene import SCENE_TOPIC
from robust_adaptive_control.viewing.foxglove_scene import SIGNALS_TOPIC
from robust_adaptive_control.viewing.layout import LAYOUT_FILE
from robust_adaptive_control.viewing.layout import layout_json

ROOT = Path(__file__).resolve().parents[1]
ARM = default_arm()


def panels(node):
    if isinstance(node, dict):
        if node.get('type') == 'panel':
            yield node
        for value in node.values():
            yield from panels(value)
    elif isinstance(node, list):
        for value in node:
            yield from panels(value)


def tab(layout, title):
    return next(t['content'] for t in layout['content']['tabs'] if t['title'] == title)


def resolve(record, path):
    value = record
    for part in path.split('.'):
        assert isinstance(value, dict) and part in value, f'{path}: no {part!r} in {value!r}'
        value = value[part]
    return value


def test_the_shipped_file_is_the_generated_layout():
    assert (ROOT / LAYOUT_FILE).read_text(encoding='utf-8') == layout_json(), (
        'regenerate it: python -m robust_adaptive_control.viewing.layout --write '
        f'{LAYOUT_FILE}')


def test_every_plotted_series_is_in_the_records_the_view_sends():
    layout = json.loads(layout_json())
    names = ('joint1', 'joint2', 'joint3')
    cartesian = dict.fromkeys(cartesian_names(ARM.active), 0.0)
    arm = signals.arm_record(0.0, names, ARM.passive, (0, 0, 0), (0, 0, 0), (0, 0, 0),
                             cartesian, {})
    joint = signals.joint_record(0.0, 'joint1', 0.0, 0.0, dict.fromkeys(MRAC_NAMES, 0.0), {})
    checked = 0
    for title, record in (('arm', arm), ('joint', joint)):
        found = list(panels(tab(layout, title)))
        scenes = [p for p in found if p['panelType'] == 'ThreeDee']
        assert len(scenes) == 1 and list(scenes[0]['config']['topics']) == [SCENE_TOPIC]
        plots = [p for p in found if p['panelType'] == 'Plot']
        assert plots
        for plot in plots:
            for series in plot['config']['paths']:
                topic, _, path = series['value'].partition('.')
                assert topic == SIGNALS_TOPIC
                resolve(record, path)
                checked += 1
    assert checked >= 20
