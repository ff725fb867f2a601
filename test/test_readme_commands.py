"""
Every command in the README's bash blocks names something that exists.

The ``ros2`` command line is not installable here, so the commands are checked against what
they would reach: ``make`` targets in the Makefile, launch files, console scripts of setup.py,
parameters in the nodes' own tables (read-only where the README says a set is refused) and
the services the nodes create. The console scripts with a ``--help`` run it.
"""

from pathlib import Path
import re
import shlex
import subprocess
import sys

import pytest
from robust_adaptive_control.nodes import param_docs

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text()
PACKAGE = 'robust_adaptive_control'
NODE_MODULES = {'simulator': 'simulator_node', 'controller': 'controller_node',
                'trajectory': 'trajectory_node', 'recorder': 'recorder_node',
                'replay': 'replay_node'}
ROS_OWN = {'use_sim_time'}  # declared by rclpy itself on every node
JOINTS = ('joint1', 'joint2', 'joint3')  # the names that services such as fail_joint/<name> take


def commands() -> list[tuple[str, str]]:
    """
    Return (command, comment) of every command in the README's bash blocks.

    Continuation lines are joined; a comment-only line (an expected output) belongs to the
    command before it.
    """
    out: list[tuple[str, str]] = []
    for block in re.findall(r'```bash\n(.*?)```', README, re.S):
        text = block.replace('\\\n', ' ')
        for line in text.splitlines():
            command, _, comment = line.partition('#')
            if not command.strip() and comment.strip() and out:
                out[-1] = (out[-1][0], f'{out[-1][1]} {comment.strip()}'.strip())
                continue
            for part in command.split('&&'):
                if part.strip():
                    out.append((part.strip(), comment.strip()))
    return out


def console_scripts() -> dict[str, str]:
    """Return script name -> 'module:function' from setup.py."""
    setup = (ROOT / 'setup.py').read_text()
    return dict(re.findall(r"'(\w+) = ([\w.]+:\w+)'", setup))


def services(node: str) -> set[str]:
    """Return the service names a node creates (``~/...`` resolved, ``{name}`` per joint)."""
    source = (ROOT / PACKAGE / 'nodes' / f'{NODE_MODULES[node]}.py').read_text()
    found = set()
    for name in re.findall(r"create_service\(\w+, f?'~/([\w/{}]+)'", source):
        for joint in (JOINTS if '{name}' in name else ('',)):
            found.add(f'/{node}/' + name.replace('{name}', joint))
    return found


def ros_parameters(words: list[str]) -> list[str]:
    """Return the names of every ``-p name:=value`` in a command line."""
    return [words[i + 1].split(':=')[0] for i, word in enumerate(words[:-1]) if word == '-p']


ALL = commands()


def test_the_readme_has_the_commands_this_test_reads():
    kinds = {shlex.split(c)[0] for c, _ in ALL}
    assert {'make', 'ros2', 'analyze', 'replay'} <= kinds, kinds


@pytest.mark.parametrize(('command', 'comment'), ALL, ids=[c for c, _ in ALL])
def test_a_readme_command_names_what_exists(command, comment):
    words = shlex.split(command)
    tables = {name: {row.name: row for row in table}
              for name, table in param_docs.node_tables().items()}
    scripts = console_scripts()
    if words[0] == 'make':
        makefile = (ROOT / 'Makefile').read_text()
        assert re.search(rf'^{re.escape(words[1])}:', makefile, re.M), words[1]
    elif words[:2] == ['ros2', 'launch']:
        assert words[2] == PACKAGE and (ROOT / 'launch' / words[3]).is_file(), words[3]
        launch_source = (ROOT / PACKAGE / 'launch_common.py').read_text()
        for argument in (w.split(':=')[0] for w in words[4:] if ':=' in w):
            assert f"DeclareLaunchArgument('{argument}'" in launch_source, argument
    elif words[:2] == ['ros2', 'run']:
        assert words[2] == PACKAGE and words[3] in scripts, words[3]
        for name in ros_parameters(words):
            assert name in tables[words[3]] or name in ROS_OWN, (words[3], name)
    elif words[:3] == ['ros2', 'param', 'set']:
        node, name = words[3].lstrip('/'), words[4]
        assert name in tables[node], (node, name)
        refused = 'read-only' in comment
        assert tables[node][name].read_only == refused, (node, name, comment)
    elif words[:3] == ['ros2', 'service', 'call']:
        node = words[3].split('/')[1]
        assert words[3] in services(node), (words[3], sorted(services(node)))
    elif words[:3] == ['ros2', 'bag', 'info']:
        pass  # rosbag2's own command: our bags are rosbag2-format (docs/recording.md)
    elif words[0] in scripts:
        node = words[0]
        if node in tables:
            for name in ros_parameters(words):
                assert name in tables[node] or name in ROS_OWN, (node, name)
        else:
            module = scripts[node].split(':')[0]
            result = subprocess.run([sys.executable, '-m', module, '--help'],
                                    capture_output=True, text=True, timeout=120)
            assert result.returncode == 0, result.stderr
            for option in (w for w in words[1:] if w.startswith('--')):
                assert option in result.stdout, (node, option)
    else:
        assert words[0] in {'mkdir', 'cd', 'export', 'pip', 'source', 'colcon', 'git'}, command
