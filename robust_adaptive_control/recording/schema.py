"""
Message definitions (MCAP schemas) and type hashes of ROS 2 message types, as rosbag2 builds them.

Source: ros2/rosbag2@jazzy ``rosbag2_cpp/src/rosbag2_cpp/message_definitions/
local_message_definition_source.cpp`` (``get_full_text``) and
``docs/message_definition_encoding.md``; docs/recording.md summarises the rules.
The text is the root ``.msg`` file verbatim, then each dependency once, depth-first, with its
dependencies sorted, each after a line of 80 ``=`` and a ``MSG: <pkg>/<Type>`` line. Where a
``.msg`` file is missing anywhere in the tree, rosbag2 falls back to the ``.idl`` files
(encoding ``ros2idl``); :func:`schema_definition` does the same.
"""

from collections.abc import Sequence
import functools
import json
import os
from pathlib import Path
import re
import sys

from robust_adaptive_control.recording.errors import MessageDefinitionError

ROS2MSG = 'ros2msg'
ROS2IDL = 'ros2idl'

PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string'})

# rosbag2's regular expressions, ported as they are (std::regex has no multiline mode, so ``^``
# is the start of the text only; ``re.ASCII`` keeps ``\s`` to the ASCII set as in C++).
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+', re.ASCII)
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)', re.ASCII)
_ROS_NAME = '[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(f'({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})', re.ASCII)
_DELIMITER = '=' * 80 + '\n'
_MAX_DEPTH = 50
_EXTENSIONS = {ROS2MSG: '.msg', ROS2IDL: '.idl'}
_LABELS = {ROS2MSG: 'MSG: ', ROS2IDL: 'IDL: '}


class _DefinitionNotFound(MessageDefinitionError):
    """One definition file of the tree is missing (rosbag2 then retries with ``.idl`` files)."""


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """
    Split ``pkg/msg/Type`` or ``pkg/Type`` into package, namespace and type.

    :param type_name: a ROS 2 interface name, with or without its ``msg`` namespace.
    :return: ``(package, namespace, type)``; the namespace is ``msg`` when it is left out.
    :raises MessageDefinitionError: the name is not of either form.
    """
    match = _TYPE_NAME.fullmatch(type_name)
    if match is None:
        raise MessageDefinitionError(
            f'message type {type_name!r} is not of the form pkg/msg/Type or pkg/Type')
    package, namespace, name = match.groups()
    return package, namespace or 'msg', name


def normalize_type_name(type_name: str) -> str:
    """
    Return the full ``pkg/msg/Type`` form that rosbag2 stores as the topic type.

    :param type_name: ``pkg/msg/Type`` or ``pkg/Type``.
    :return: ``pkg/msg/Type``.
    """
    return '/'.join(split_type_name(type_name))


def default_share_dirs() -> tuple[Path, ...]:
    """
    Return the ``share`` folders searched for definitions: ``AMENT_PREFIX_PATH``, then sys.prefix.

    The virtual environment holding the ``ros-jazzy-*`` wheels is an ament prefix itself, so it
    is searched even where ``AMENT_PREFIX_PATH`` is not set.

    :return: ``<prefix>/share`` for each prefix, in search order, without repeats.
    """
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return tuple(dict.fromkeys(Path(p) / 'share' for p in prefixes))


def _share_dirs(share_dirs: Sequence[str | os.PathLike] | None) -> tuple[Path, ...]:
    if share_dirs is None:
        return default_share_dirs()
    return tuple(Path(d) for d in share_dirs)


def _find_file(type_name: str, extension: str, share_dirs: tuple[Path, ...]) -> Path | None:
    package, namespace, name = split_type_name(type_name)
    for share in share_dirs:
        candidate = share / package / namespace / (name + extension)
        if candidate.is_file():
            return candidate
    return None


def _dependencies(text: str, encoding: str, package: str) -> list[str]:
    if encoding == ROS2IDL:
        return sorted(set(_IDL_INCLUDE.findall(text)))
    found = set()
    for field_type in _MSG_FIELD_TYPE.findall(text):
        if field_type in PRIMITIVE_TYPES:
            continue
        found.add(field_type if '/' in field_type else f'{package}/{field_type}')
    # rosbag2 keeps them in a std::set<std::string>: byte order, which is code point order here.
    return sorted(found)


class _Builder:
    """Depth-first assembly of one full definition text (``append_recursive`` in rosbag2)."""

    def __init__(self, encoding: str, share_dirs: tuple[Path, ...]) -> None:
        self._encoding = encoding
        self._share_dirs = share_dirs
        self._seen: set[str] = set()

    def delimiter(self, type_name: str) -> str:
        return _DELIMITER + _LABELS[self._encoding] + type_name + '\n'

    def build(self, type_name: str, depth: int = _MAX_DEPTH) -> str:
        if depth <= 0:
            raise MessageDefinitionError(f'definition of {type_name} nests too deeply')
        path = _find_file(type_name, _EXTENSIONS[self._encoding], self._share_dirs)
        if path is None:
            raise _DefinitionNotFound(type_name)
        # surrogateescape keeps any byte that is not UTF-8 so the text encodes back unchanged.
        text = path.read_bytes().decode('utf-8', 'surrogateescape')
        parts = [text]
        for dependency in _dependencies(text, self._encoding, split_type_name(type_name)[0]):
            if dependency not in self._seen:
                self._seen.add(dependency)
                parts.append('\n' + self.delimiter(dependency))
                parts.append(self.build(dependency, depth - 1))
        return ''.join(parts)


@functools.lru_cache(maxsize=256)
def _cached_definition(type_name: str, share_dirs: tuple[Path, ...]) -> tuple[str, str]:
    split_type_name(type_name)
    try:
        return ROS2MSG, _Builder(ROS2MSG, share_dirs).build(type_name)
    except _DefinitionNotFound as missing_msg:
        builder = _Builder(ROS2IDL, share_dirs)
        try:
            return ROS2IDL, builder.delimiter(type_name) + builder.build(type_name)
        except _DefinitionNotFound as missing_idl:
            searched = ', '.join(str(d) for d in share_dirs)
            raise MessageDefinitionError(
                f'no message definition for {type_name}: {missing_msg}.msg and {missing_idl}.idl '
                f'are not installed under any of: {searched} (set AMENT_PREFIX_PATH to the '
                'prefix that holds the package)') from None


def schema_definition(
        type_name: str, share_dirs: Sequence[str | os.PathLike] | None = None) -> tuple[str, str]:
    """
    Return the MCAP schema encoding and text that rosbag2 writes for a message type.

    :param type_name: ``pkg/msg/Type`` or ``pkg/Type``.
    :param share_dirs: ``<prefix>/share`` folders to search, in order; default
        :func:`default_share_dirs`.
    :return: ``('ros2msg', text)``, or ``('ros2idl', text)`` where a ``.msg`` file of the tree
        is missing but the ``.idl`` files exist (rosbag2's fallback).
    :raises MessageDefinitionError: the type name is malformed or no definition is installed.
    """
    return _cached_definition(type_name, _share_dirs(share_dirs))


def message_definition(
        type_name: str, share_dirs: Sequence[str | os.PathLike] | None = None) -> str:
    """
    Return the ``ros2msg`` definition text of a message type, byte for byte as rosbag2 builds it.

    :param type_name: ``pkg/msg/Type`` or ``pkg/Type``.
    :param share_dirs: ``<prefix>/share`` folders to search, in order; default
        :func:`default_share_dirs`.
    :return: the root ``.msg`` text followed by each dependency once, depth-first.
    :raises MessageDefinitionError: a ``.msg`` file of the tree is missing (only ``.idl`` files
        exist: see :func:`schema_definition`), or the type name is malformed.
    """
    encoding, text = schema_definition(type_name, share_dirs)
    if encoding != ROS2MSG:
        raise MessageDefinitionError(
            f'{type_name} has no complete .msg definition tree (rosbag2 stores it as ros2idl)')
    return text


def type_hash(type_name: str, share_dirs: Sequence[str | os.PathLike] | None = None) -> str:
    """
    Return the type description hash (``RIHS01_<64 hex>``) shipped with a message type.

    It comes from ``share/<pkg>/msg/<Type>.json`` (``type_hashes`` list), the same value a
    publisher of that type reports through discovery.

    :param type_name: ``pkg/msg/Type`` or ``pkg/Type``.
    :param share_dirs: ``<prefix>/share`` folders to search, in order; default
        :func:`default_share_dirs`.
    :return: the hash string, or ``''`` where the type or its ``.json`` file is unknown.
    """
    full_name = normalize_type_name(type_name)
    path = _find_file(full_name, '.json', _share_dirs(share_dirs))
    if path is None:
        return ''
    try:
        entries = json.loads(path.read_text(encoding='utf-8')).get('type_hashes', [])
    except (OSError, ValueError, AttributeError):
        return ''
    for entry in entries:
        if isinstance(entry, dict) and entry.get('type_name') == full_name:
            return str(entry.get('hash_string', ''))
    return ''
