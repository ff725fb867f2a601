"""
The package's layers: no module imports from a layer above its own (docs/architecture.md).

Every import in every module of ``robust_adaptive_control`` is read from its syntax tree (the
ones inside functions too) and checked against the order below. Siblings of one layer do not
import each other either (the nodes and the analysis stay independent).
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'robust_adaptive_control'
# Lowest first. A module may import its own package and any lower layer.
LAYERS = (
    ('units', 'settings'),       # unit constants; parameter tables as plain data
    ('dynamics', 'recording'),   # the plant models; bags (pure Python, no rclpy)
    ('planning',),               # paths, singularity maps, reference streams
    ('control',),                # the laws and their timing rules
    ('scenarios', 'viewing'),    # the headless closed-loop runs; the live view's scene
    ('stall_runs',),             # controller stalls simulated headless (over the scenarios)
    ('analysis', 'nodes'),       # metrics, bands, figures / the rclpy nodes
    ('batch',),                  # compiled closed loops over a batch of runs
    ('studies',),                # study files, sweeps, summaries, tuning
    ('launch_common',),          # node parameters of the demo and the launch files
    ('domain',),                 # DDS set-up of our processes (finds the discovery profile)
    ('cli',),                    # the command-line tools
)
LAYER = {part: level for level, parts in enumerate(LAYERS) for part in parts}


def _part(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def imports_of(path: Path) -> list[tuple[int, str]]:
    """Return (line, first part below the package) of every package import in ``path``."""
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f'{path}:{node.lineno}: relative import; use the full name')
        names = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                 else [node.module] if isinstance(node, ast.ImportFrom) and node.module
                 else [])
        for name in names:
            parts = name.split('.')
            if parts[0] != 'robust_adaptive_control':
                continue
            if len(parts) > 1:
                found.append((node.lineno, parts[1]))
            elif isinstance(node, ast.ImportFrom):  # from robust_adaptive_control import x
                found.extend((node.lineno, alias.name) for alias in node.names)
    return found


def modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob('*.py') if p.name != '__init__.py'
                  or p.parent != PACKAGE)


def test_every_module_belongs_to_a_layer():
    assert set(LAYER) == {_part(p) for p in modules()} - {'__init__'}


def test_no_import_goes_up_or_sideways():
    wrong = []
    for path in modules():
        own = _part(path)
        for line, target in imports_of(path):
            if target == own:
                continue
            if target not in LAYER:
                wrong.append(f'{path.relative_to(PACKAGE.parent)}:{line} imports unknown {target}')
            elif LAYER[target] >= LAYER[own]:
                wrong.append(f'{path.relative_to(PACKAGE.parent)}:{line}: {own} (layer '
                             f'{LAYER[own]}) imports {target} (layer {LAYER[target]})')
    assert wrong == []


@pytest.mark.parametrize(('source', 'found'), [
    ('from robust_adaptive_control.analysis.metrics import x\n', [(1, 'analysis')]),
    ('def f():\n    import robust_adaptive_control.cli.demo\n', [(2, 'cli')]),
    ('from robust_adaptive_control import scenarios\n', [(1, 'scenarios')]),
    ('import numpy\nfrom os import path\n', []),
])
def test_the_reader_finds_imports_anywhere(tmp_path, source, found):
    # The check above can fail: an upward import inside a function is found like any other.
    module = tmp_path / 'm.py'
    module.write_text(source)
    assert imports_of(module) == found
