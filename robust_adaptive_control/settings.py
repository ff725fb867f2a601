"""
Parameter tables as plain data: one :class:`ParamSpec` row per parameter, no ROS.

Every node's table is a sequence of rows (``nodes/<node>_config.py``); the nodes bind them to
rclpy descriptors and callbacks (:mod:`.nodes.params`), the README's and the docs' tables are
generated from them (:mod:`.nodes.param_docs`), and anything else (tests, studies, the demo)
can read a default or a range without importing rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml


@dataclass(frozen=True)
class ParamSpec:
    """
    One row of a node's parameter table.

    :param name: parameter name, dotted for groups (``arm.masses``); units never in the name.
    :param default: default value; its Python type fixes the parameter type (write floats as
        ``1.0``, arrays as lists of one element type).
    :param description: meaning, unit and valid values, shown by ``ros2 param describe``.
    :param read_only: True for structure (model, rate, topics, physical data).
    :param range: inclusive ``(low, high)`` bounds for a number: an ``IntegerRange`` when the
        default is an int, a ``FloatingPointRange`` when it is a float; rclpy then refuses
        values outside before any callback runs.
    :param constraints: free text for ``additional_constraints`` (e.g. the allowed strings).
    :param dynamic_typing: accept any type (the builder then checks it), e.g. a parameter that
        is either a bool mask or a list of joint numbers.
    :param renamed_from: the parameter's former name, still accepted for one release (from a
        params file, ``-p`` or ``ros2 param set``) with a deprecation warning; the value goes
        to this row (:class:`ValidatedParameters`).
    """

    name: str
    default: Any
    description: str
    read_only: bool = False
    range: tuple[float, float] | None = None
    constraints: str = ''
    dynamic_typing: bool = False
    renamed_from: str = ''

    def __post_init__(self) -> None:
        if self.range is not None and (isinstance(self.default, bool)
                                       or not isinstance(self.default, (int, float))):
            raise TypeError(f'parameter {self.name}: a range needs a numeric default')


def deprecated_alias(row: ParamSpec) -> ParamSpec:
    """Return the row of a renamed parameter's former name (same type, range and rules)."""
    return ParamSpec(row.renamed_from, row.default, f'deprecated: use {row.name} (the same '
                     f'parameter; this name goes in the next release). {row.description}',
                     read_only=row.read_only, range=row.range, constraints=row.constraints,
                     dynamic_typing=row.dynamic_typing)


def read_yaml(path: str | Path, what: str) -> Any:
    """
    Read a YAML file (a parameter file, a study), with one clear error.

    :param path: the file.
    :param what: what it is, for the message (``the study file``).
    :raises ValueError: ``cannot read <what> <path>: <reason>`` or ``<what> <path> is not valid
        YAML: <parser message>``.
    """
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text(encoding='utf-8'))
    except OSError as exc:
        raise ValueError(f'cannot read {what} {path}: {exc.strerror}') from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ValueError(f'{what} {path} is not valid YAML: {exc}') from None
