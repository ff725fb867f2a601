"""The README stays true: generated parameter tables, the two commands, CI calling the test one."""

from pathlib import Path

import pytest
from robust_adaptive_control.nodes import param_docs

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text()


def test_parameter_tables_match_the_nodes():
    """Regenerate with `python -m robust_adaptive_control.nodes.param_docs --write README.md`."""
    tables = param_docs.node_tables()
    found = param_docs.blocks(README)
    missing = set(tables) - set(found)
    assert not missing, f'README lacks parameter blocks for {missing}'
    for name, table in tables.items():
        assert found[name] == param_docs.markdown_table(table), (
            f'the README table of {name} is out of date: run '
            f'`.venv/bin/python -m robust_adaptive_control.nodes.param_docs --write README.md`')


def test_every_declared_parameter_is_documented():
    for name, table in param_docs.node_tables().items():
        for row in table:
            assert f'`{row.name}`' in README, f'{name}: parameter {row.name} not in the README'


def test_the_two_commands_and_ci():
    assert 'make demo' in README and 'make test' in README
    ci = (ROOT / '.ci' / 'run').read_text()
    assert 'make test' in ci, '.ci/run must call the README test command'


def test_linked_files_exist():
    for line in README.splitlines():
        for part in line.split('](')[1:]:
            target = part.split(')')[0]
            if target.startswith(('http', '#')) or ' ' in target:
                continue
            assert (ROOT / target).exists(), f'README links to missing {target}'


@pytest.mark.parametrize(('doc', 'nodes'), [
    ('simulator.md', ('simulator',)), ('controller.md', ('controller',)),
    ('trajectory.md', ('trajectory',)), ('recording.md', ('recorder', 'replay')),
    ('viewing.md', ('viewer',))])
def test_the_node_docs_show_the_generated_parameter_tables(doc, nodes):
    """Regenerate with `python -m robust_adaptive_control.nodes.param_docs --write docs/<doc>`."""
    tables = param_docs.node_tables()
    found = param_docs.blocks((ROOT / 'docs' / doc).read_text())
    assert set(found) == set(nodes), f'docs/{doc} has parameter blocks for {sorted(found)}'
    for name in nodes:
        assert found[name] == param_docs.markdown_table(tables[name]), (
            f'docs/{doc}: the {name} table differs from the code; regenerate it with '
            f'`.venv/bin/python -m robust_adaptive_control.nodes.param_docs --write docs/{doc}`')
