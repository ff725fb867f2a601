"""
Markdown tables of every node's parameters, generated from the nodes' own parameter tables.

The parameter tables of the README and of docs/<node>.md sit between ``<!-- params:<node> -->``
and ``<!-- /params:<node> -->`` markers and are produced by this module, so they cannot drift from
the code (``test/test_readme.py`` compares them). Regenerate after changing a table::

    .venv/bin/python -m robust_adaptive_control.nodes.param_docs --write README.md
    .venv/bin/python -m robust_adaptive_control.nodes.param_docs --write docs/simulator.md
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
import re
import sys

from robust_adaptive_control.settings import ParamSpec


def node_tables() -> dict[str, Sequence[ParamSpec]]:
    """Return node name -> parameter table, for every node of the package."""
    from robust_adaptive_control.nodes import controller_config
    from robust_adaptive_control.nodes import recorder_config
    from robust_adaptive_control.nodes import replay_config
    from robust_adaptive_control.nodes import simulator_config
    from robust_adaptive_control.nodes import trajectory_config
    from robust_adaptive_control.nodes import viewer_config

    return {
        'simulator': simulator_config.parameter_table(),
        'controller': controller_config.TABLE,
        'trajectory': trajectory_config.TABLE,
        'recorder': recorder_config.TABLE,
        'replay': replay_config.TABLE,
        'viewer': viewer_config.TABLE,
    }


def _value(value: object) -> str:
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_value(v) for v in value) + ']'
    if isinstance(value, str):
        return f"'{value}'" if value else "''"
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        text = f'{value:.6g}'
        # Keep a decimal point: ROS refuses an integer literal for a double parameter.
        return text if ('.' in text or 'e' in text or 'n' in text) else text + '.0'
    return repr(value)


def _cell(text: str) -> str:
    return text.replace('|', '\\|').replace('\n', ' ')


def markdown_table(table: Sequence[ParamSpec]) -> str:
    """Return one node's parameters as a markdown table (name, default, range, kind, meaning)."""
    lines = ['| parameter | default | range | set at run time | meaning (unit) |',
             '| --- | --- | --- | --- | --- |']
    for row in table:
        rng = '' if row.range is None else f'[{_value(row.range[0])}, {_value(row.range[1])}]'
        if row.constraints:
            rng = f'{rng} {row.constraints}'.strip()
        kind = 'no (read-only)' if row.read_only else 'yes'
        meaning = row.description
        if row.renamed_from:
            meaning += (f' (formerly `{row.renamed_from}`, still accepted with a deprecation '
                        'warning until the next release)')
        lines.append(f'| `{row.name}` | `{_cell(_value(row.default))}` | {_cell(rng)} | {kind} | '
                     f'{_cell(meaning)} |')
    return '\n'.join(lines)


def _block(name: str) -> re.Pattern[str]:
    return re.compile(rf'(<!-- params:{name} -->)(.*?)(<!-- /params:{name} -->)', re.S)


def update(text: str, tables: dict[str, Sequence[ParamSpec]]) -> str:
    """Replace every marked block of ``text`` by the generated table of its node."""
    for name, table in tables.items():
        text = _block(name).sub(
            lambda m, t=table: f'{m.group(1)}\n{markdown_table(t)}\n{m.group(3)}', text)
    return text


def blocks(text: str) -> dict[str, str]:
    """Return node name -> the table text between its markers, for the markers present."""
    return {name: m.group(2).strip('\n') for name in node_tables()
            if (m := _block(name).search(text))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description='Print or update the parameter tables.')
    parser.add_argument('--write', type=Path, help='update the marked blocks of this file')
    args = parser.parse_args(argv)
    tables = node_tables()
    if args.write is None:
        for name, table in tables.items():
            print(f'### {name}\n\n{markdown_table(table)}\n')
        return 0
    args.write.write_text(update(args.write.read_text(), tables))
    return 0


if __name__ == '__main__':
    sys.exit(main())
