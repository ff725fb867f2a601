"""Tests of recording.cdr: the CDR parsers agree with the schema decoder and rclpy."""


from geometry_msgs.msg import PointStamped
import pytest
from rclpy.serialization import serialize_message
from robust_adaptive_control.nodes.reference_conversions import window_to_trajectory
from robust_adaptive_control.planning.reference_stream import sample_window
from robust_adaptive_control.planning.reference_stream import Window
from robust_adaptive_control.recording import cdr
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.units import NS_PER_S
from sensor_msgs.msg import JointState
from support.run_bags import status_message
from support.run_bags import STATUS_TYPE


def _schema_decode(type_name: str, data: bytes):
    from mcap_ros2._dynamic import generate_dynamic
    from robust_adaptive_control.recording.schema import schema_definition

    _, text = schema_definition(type_name)
    return generate_dynamic(type_name, text)[type_name](data)


def test_trajectory_parser_reads_back_the_node_message():
    window = sample_window(lambda t: ((t, 2 * t), (1.0, 2.0), (0.0, -1.0)), 1.25, 0.05, 0.01)
    data = serialize_message(window_to_trajectory(window, ('x', 'y'), frame_id='base'))
    names, parts = cdr.parse_joint_trajectory(data)
    back = Window(*parts)
    assert names == ('x', 'y')
    assert back.times == window.times
    assert back.positions == window.positions
    assert back.accelerations == window.accelerations
    decoded = _schema_decode('trajectory_msgs/msg/JointTrajectory', data)
    assert [list(p.velocities) for p in decoded.points] == [list(v) for v in back.velocities]


def test_point_parser_agrees_with_the_schema_decoder():
    msg = PointStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 5
    msg.header.frame_id = 'arm_base'
    msg.point.x, msg.point.y, msg.point.z = 0.25, -0.125, 9.0
    data = serialize_message(msg)
    assert cdr.parse_point_stamped(data) == (3 * NS_PER_S + 5, 0.25, -0.125)
    decoded = _schema_decode('geometry_msgs/msg/PointStamped', data)
    assert (decoded.point.x, decoded.point.y) == (0.25, -0.125)


@pytest.mark.parametrize('names, position, velocity, effort, frame', [
    (['joint1', 'joint2', 'joint3'], [0.1, -2.0, 3.5], [1.0, 2.0, 3.0], [0.0, 0.5, 0.0], ''),
    (['e', 'theta_hat_0', 'saturated'], [1e-300, -0.0, 7.25], [], [], 'odd_frame'),
    (['j'], [], [], [], 'x'),
])
def test_cdr_reader_agrees_with_the_schema_decoder(names, position, velocity, effort, frame):
    msg = JointState(name=names, position=position, velocity=velocity, effort=effort)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345_678_901
    msg.header.frame_id = frame
    data = serialize_message(msg)
    parse = cdr.JointStateParser()
    for _ in range(2):  # the second read reuses the cached name block
        stamp, got_names, got_pos, got_vel, got_eff = parse(data)
        assert stamp == 12 * NS_PER_S + 345_678_901
        assert got_names == tuple(names)
        assert (got_pos, got_vel, got_eff) == (tuple(position), tuple(velocity), tuple(effort))
    decoded = _schema_decode('sensor_msgs/msg/JointState', data)
    assert list(got_pos) == list(decoded.position) and list(got_names) == list(decoded.name)


def test_cdr_reader_reads_the_float64_array_and_refuses_other_encodings():
    from std_msgs.msg import Float64MultiArray
    from std_msgs.msg import MultiArrayDimension

    msg = Float64MultiArray(data=[1.5, -2.5])
    msg.layout.dim = [MultiArrayDimension(label='joints', size=2, stride=2)]
    msg.layout.data_offset = 0
    assert cdr.parse_float64_array(serialize_message(msg)) == (1.5, -2.5)
    with pytest.raises(BagError, match='not plain CDR'):
        cdr.CdrReader(b'\x00\x03\x00\x00')


@pytest.mark.parametrize('values', [{}, {'failed_joints': 'joint3', 'failure_times': ''},
                                    {'k': 'v\u00e9', 'empty': ''}])
def test_diagnostic_status_parser_agrees_with_the_schema_decoder(values):
    data = serialize_message(status_message(values, level=2, name='n', message='m'))
    got = cdr.parse_diagnostic_status(data)
    assert (got.level, got.name, got.message, got.hardware_id) == (2, 'n', 'm', 'arm')
    assert got.values == values
    decoded = _schema_decode(STATUS_TYPE, data)
    assert {kv.key: kv.value for kv in decoded.values} == got.values


def test_diagnostic_array_parser_reads_every_status():
    from diagnostic_msgs.msg import DiagnosticArray

    array = DiagnosticArray(status=[status_message({'a': '1'}, name='x'),
                                    status_message({}, level=2, name='trajectory: reference',
                                                   message='why')])
    array.header.stamp.sec, array.header.frame_id = 3, 'base'
    got = cdr.parse_diagnostic_array(serialize_message(array))
    assert [(s.level, s.name, s.message, s.values) for s in got] == [
        (0, 'x', 'ok', {'a': '1'}), (2, 'trajectory: reference', 'why', {})]
    assert cdr.parse_diagnostic_array(serialize_message(DiagnosticArray())) == ()



def test_the_answer_tag_of_a_command_is_read_from_its_layout():
    from robust_adaptive_control.nodes.conversions import fill_float64_array
    from robust_adaptive_control.nodes.conversions import float64_array_message
    from robust_adaptive_control.nodes.conversions import tag_command

    msg = fill_float64_array(float64_array_message(2, tagged=True), (1.5, -2.0))
    labels, values = cdr.parse_labelled_float64_array(serialize_message(tag_command(msg, 7000)))
    assert values == (1.5, -2.0) and cdr.answered_stamp(labels) == 7000
    assert cdr.answered_stamp(cdr.parse_labelled_float64_array(
        serialize_message(tag_command(msg, None)))[0]) == -1  # a safety zero answers no state
    untagged = fill_float64_array(float64_array_message(2), (1.5, -2.0))
    assert cdr.parse_labelled_float64_array(serialize_message(untagged)) == ((), (1.5, -2.0))
    assert cdr.answered_stamp(('answers_ns:12x',)) == -1 and cdr.answered_stamp(('other',)) == -1
