"""Tests of recording.schema: definition texts as rosbag2 builds them, type hashes."""

from pathlib import Path
import sys

from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
import pytest
from robust_adaptive_control.recording import schema
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.recording.errors import MessageDefinitionError
from rosbags.typesys import get_types_from_msg
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores

SHARE = Path(sys.prefix) / 'share'
SEPARATOR = '\n' + '=' * 80 + '\n'


def _msg(package: str, name: str) -> str:
    return (SHARE / package / 'msg' / f'{name}.msg').read_text()


def _expected(*parts: tuple[str, str]) -> str:
    """Root file, then 'MSG: pkg/Type' sections in the given order (the notes' rule)."""
    (root_pkg, root_name), *deps = parts
    text = _msg(root_pkg, root_name)
    for package, name in deps:
        text += SEPARATOR + f'MSG: {package}/{name}\n' + _msg(package, name)
    return text


def test_joint_state_text_is_byte_equal_to_the_rule():
    expected = _expected(('sensor_msgs', 'JointState'), ('std_msgs', 'Header'),
                         ('builtin_interfaces', 'Time'))
    assert schema.message_definition('sensor_msgs/msg/JointState') == expected


def test_float64_multi_array_text_has_two_separators_in_order():
    expected = _expected(('std_msgs', 'Float64MultiArray'), ('std_msgs', 'MultiArrayLayout'),
                         ('std_msgs', 'MultiArrayDimension'))
    text = schema.message_definition('std_msgs/msg/Float64MultiArray')
    assert text == expected
    assert text.count('=' * 80) == 2


def test_parameter_descriptor_dependencies_sorted_and_verbatim():
    expected = _expected(('rcl_interfaces', 'ParameterDescriptor'),
                         ('rcl_interfaces', 'FloatingPointRange'),
                         ('rcl_interfaces', 'IntegerRange'))
    text = schema.message_definition('rcl_interfaces/msg/ParameterDescriptor')
    assert text == expected
    # defaults and bounded arrays stay as written
    assert 'bool read_only false' in text
    assert 'FloatingPointRange[<=1] floating_point_range' in text


def test_each_dependency_appears_once_depth_first():
    # DiagnosticArray -> DiagnosticStatus -> KeyValue; then Header -> Time (sorted: d < s).
    text = schema.message_definition('diagnostic_msgs/msg/DiagnosticArray')
    labels = [line for line in text.splitlines() if line.startswith('MSG: ')]
    assert labels == ['MSG: diagnostic_msgs/DiagnosticStatus', 'MSG: diagnostic_msgs/KeyValue',
                      'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']


def test_short_type_name_accepted():
    assert (schema.message_definition('sensor_msgs/JointState')
            == schema.message_definition('sensor_msgs/msg/JointState'))
    assert schema.normalize_type_name('std_msgs/Float64') == 'std_msgs/msg/Float64'


@pytest.mark.parametrize('type_name', [
    'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray', 'rosgraph_msgs/msg/Clock',
    'rcl_interfaces/msg/ParameterDescriptor', 'rcl_interfaces/msg/ParameterEvent',
    'rcl_interfaces/msg/Log', 'diagnostic_msgs/msg/DiagnosticArray',
    'geometry_msgs/msg/PoseStamped', 'sensor_msgs/msg/BatteryState'])
def test_rosbags_parses_text_and_its_hash_equals_shipped_hash(type_name):
    text = schema.message_definition(type_name)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, type_name))
    assert store.hash_rihs01(type_name) == schema.type_hash(type_name)
    record = Schema(id=1, name=type_name, encoding='ros2msg', data=text.encode())
    assert DecoderFactory().decoder_for('cdr', record) is not None


def test_type_hash_joint_state_matches_the_notes():
    value = schema.type_hash('sensor_msgs/msg/JointState')
    assert value.startswith('RIHS01_a13ee3a3') and value.endswith('9179260e')
    assert len(value) == len('RIHS01_') + 64


def _write(share: Path, package: str, name: str, text: str, ext: str = '.msg') -> None:
    folder = share / package / 'msg'
    folder.mkdir(parents=True, exist_ok=True)
    (folder / (name + ext)).write_text(text)


def test_synthetic_package_rules(tmp_path):
    """Constants, defaults, comments, bounded strings and same-package types, by hand."""
    share = tmp_path / 'share'
    outer = ('# Zed comment: Header words here do not count\n'
             'uint8 MODE_A=1\n'
             'string<=8 label\n'
             'Inner[<=2] inners\n'
             'pkg_b/Other other  # trailing comment\n'
             'float64 gain 1.5\n')
    inner = 'int32[3] values\n'
    other = 'pkg_a/Inner again\nbool flag\n'
    _write(share, 'pkg_a', 'Outer', outer)
    _write(share, 'pkg_a', 'Inner', inner)
    _write(share, 'pkg_b', 'Other', other)
    # Outer's deps sorted: pkg_a/Inner < pkg_b/Other; Other's pkg_a/Inner is already seen.
    expected = (outer + SEPARATOR + 'MSG: pkg_a/Inner\n' + inner
                + SEPARATOR + 'MSG: pkg_b/Other\n' + other)
    assert schema.message_definition('pkg_a/msg/Outer', [share]) == expected
    assert schema.schema_definition('pkg_a/Outer', [share]) == ('ros2msg', expected)


def test_wstring_falls_back_to_idl_like_rosbag2(tmp_path):
    share = tmp_path / 'share'
    _write(share, 'pkg_w', 'Wide', 'wstring text\n')
    idl = 'module pkg_w { module msg { struct Wide { wstring text; }; }; };\n'
    _write(share, 'pkg_w', 'Wide', idl, '.idl')
    encoding, text = schema.schema_definition('pkg_w/msg/Wide', [share])
    assert encoding == 'ros2idl'
    assert text == '=' * 80 + '\nIDL: pkg_w/msg/Wide\n' + idl
    with pytest.raises(MessageDefinitionError, match='ros2idl'):
        schema.message_definition('pkg_w/msg/Wide', [share])


def test_missing_definition_is_a_clear_error(tmp_path):
    with pytest.raises(MessageDefinitionError, match='no message definition for nope_msgs'):
        schema.schema_definition('nope_msgs/msg/Nothing', [tmp_path])
    assert issubclass(MessageDefinitionError, BagError)
    assert schema.type_hash('nope_msgs/msg/Nothing', [tmp_path]) == ''


@pytest.mark.parametrize('bad', ['JointState', 'sensor_msgs/', '/sensor_msgs/JointState',
                                 'a/b/c/d', '1pkg/Type', 'pkg/msg/Type\n'])
def test_malformed_type_name(bad):
    with pytest.raises(MessageDefinitionError, match='not of the form'):
        schema.split_type_name(bad)


def test_default_share_dirs_include_the_venv(monkeypatch, tmp_path):
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'{tmp_path}:{sys.prefix}')
    dirs = schema.default_share_dirs()
    assert dirs == (tmp_path / 'share', SHARE)
