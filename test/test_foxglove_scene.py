"""Tests of the Foxglove side of the view (viewing/foxglove_scene.py): messages, MCAP sink."""

import numpy as np
import pytest
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.viewing.foxglove_scene import colour
from robust_adaptive_control.viewing.foxglove_scene import open_mcap
from robust_adaptive_control.viewing.foxglove_scene import SCENE_TOPIC
from robust_adaptive_control.viewing.foxglove_scene import scene_update
from robust_adaptive_control.viewing.foxglove_scene import SIGNALS_TOPIC
from robust_adaptive_control.viewing.foxglove_scene import ViewChannels
from robust_adaptive_control.viewing.scene import arm_frame
from robust_adaptive_control.viewing.scene import COLOURS
from robust_adaptive_control.viewing.scene import joint_frame
from robust_adaptive_control.viewing.scene import PlannedPath
from robust_adaptive_control.viewing.signals import joint_record
from support.foxglove_client import protobuf_decoder
from support.foxglove_client import read_view_mcap

ARM = default_arm()
NAMES = ('joint1', 'joint2', 'joint3')


def frame(k=0, **kwargs):
    q = (0.2 + 0.1 * k, -0.5, 1.2)
    return arm_frame(k * 1_000_000, ARM.lengths, q, NAMES, ARM.passive, **kwargs)


def decoded(message):
    """Encode an SDK message and decode it again with protobuf from its schema."""
    schema = type(message).get_schema()
    return protobuf_decoder(schema.name, schema.data)(message.encode())


def ids(update):
    return [e.id for e in decoded(update).entities]


def test_the_scene_leaves_out_what_is_not_known_yet():
    assert ids(scene_update(frame())) == ['arm']
    full = frame(trace=((0.1, 0.0), (0.2, 0.0)), target=(0.2, 0.1),
                 path=PlannedPath(circle=((0.0, 0.2), (0.2, 0.0)), disc_radius=0.45))
    assert ids(scene_update(full)) == ['arm', 'path', 'nonsingular_disc', 'trace', 'target']
    refused = frame(path=PlannedPath(circle=((0.0, 0.2), (0.2, 0.0)), accepted=False))
    path = decoded(scene_update(refused)).entities[1]
    assert path.id == 'path' and path.lines[0].color.r == pytest.approx(COLOURS['refused'][0])


def test_the_joint_scene_has_the_joint_and_its_model():
    assert ids(scene_update(joint_frame(0, 0.3, 'joint1', 0.2))) == ['joint', 'model']
    assert ids(scene_update(joint_frame(0, 0.3, 'joint1'))) == ['joint']


def test_colour_roles():
    c = decoded(colour('passive'))
    assert (c.r, c.g, c.b, c.a) == COLOURS['passive']
    with pytest.raises(KeyError):
        colour('nonsense')


def test_an_mcap_sink_gets_the_same_channels_and_messages(tmp_path):
    path = tmp_path / 'view.mcap'
    channels = ViewChannels()
    writer = open_mcap(channels, str(path))
    sent = [frame(k, failed=(1,)) for k in range(5)]
    for f in sent:
        channels.log(f, {'t': f.stamp_ns / 1e9, 'tip_error': 0.01})
    channels.log(joint_frame(9_000_000, 0.1, 'joint1'),
                 joint_record(0.009, 'joint1', 0.1, 0.0, {}, {}))
    writer.close()
    channels.close()
    got = read_view_mcap(path)
    assert set(got) == {SCENE_TOPIC, SIGNALS_TOPIC}
    assert [t for t, _ in got[SCENE_TOPIC]] == [f.stamp_ns for f in sent] + [9_000_000]
    for f, (_, update) in zip(sent, got[SCENE_TOPIC], strict=False):
        arm = update.entities[0]
        np.testing.assert_allclose([(p.x, p.y) for p in arm.lines[0].points], f.points,
                                   rtol=0, atol=1e-15)
        assert [t.text for t in arm.texts] == ['joint2 (failed)', 'joint3 (passive)']
    assert got[SIGNALS_TOPIC][0][1] == {'t': 0.0, 'tip_error': 0.01}
    assert got[SIGNALS_TOPIC][-1][1]['angle'] == 0.1
