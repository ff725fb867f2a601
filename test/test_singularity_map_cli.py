"""Tests of the singularity_map command line: files written, JSON content, clean errors."""

import json
import math

import pytest
from robust_adaptive_control.cli import singularity_map as cli

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


pytestmark = pytest.mark.usefixtures('private_map_cache')  # conftest.py


def _read(folder):
    assert (folder / cli.PNG_NAME).read_bytes().startswith(PNG_SIGNATURE)
    return json.loads((folder / cli.JSON_NAME).read_text())


def test_default_run_writes_figure_and_summary(tmp_path, capsys):
    out = tmp_path / 'out'
    assert cli.main(['--output', str(out)]) == 0
    data = _read(out)
    assert data['nonsingular_radius'] == pytest.approx(0.490, abs=1e-12)
    assert data['semi_singular_range'] == pytest.approx([0.490, 1.5], abs=1e-12)
    assert data['grid_shape'] == [1441, 1441] and data['eps_d'] == 0.01
    assert data['arm']['data'] == 'nominal (default)'
    assert data['arm']['masses'] == pytest.approx([1.2, 0.64, 0.6])
    low, high = data['singular_band_half_width_rad']['q2=0']
    assert math.degrees(low) == pytest.approx(0.46, abs=0.02)
    assert math.degrees(high) == pytest.approx(1.13, abs=0.02)
    assert data['circle_check']['ok'] is True
    assert data['circle']['radius'] == 0.2
    assert 'nonsingular disc radius 0.490 m' in capsys.readouterr().out


def test_real_data_and_rejected_circle(tmp_path):
    out = tmp_path / 'real'
    assert cli.main(['--output', str(out), '--real', '--center', '0.3', '0',
                     '--resolution-deg', '1.0']) == 0
    data = _read(out)
    assert data['arm']['data'] == 'real'
    check = data['circle_check']
    assert check['ok'] is False and check['region'] == 'semi-singular'
    assert check['first_index'] == 0 and check['first_point'] == pytest.approx([0.5, 0.0])
    assert 'semi-singular' in check['reason']


def test_other_pattern_and_threshold(tmp_path):
    out = tmp_path / 'alt'
    assert cli.main(['--output', str(out), '--nominal-pattern', 'alt', '--eps-d', '0.5',
                     '--resolution-deg', '2']) == 0
    data = _read(out)
    assert data['arm']['data'] == 'nominal (alt)' and data['eps_d'] == 0.5
    assert data['nonsingular_radius'] < 0.49


@pytest.mark.parametrize(('argv', 'message'), [
    (['--radius', '-1'], 'radius must be positive'),
    (['--eps-d', 'nan'], 'eps_d'),
    (['--resolution-deg', '0'], 'resolution'),
    (['--center', 'inf', '0'], 'center x'),
])
def test_bad_values_exit_with_a_message(tmp_path, capsys, argv, message):
    assert cli.main(['--output', str(tmp_path / 'bad'), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith('singularity_map: error:') and message in err
    assert 'Traceback' not in err


@pytest.mark.parametrize('argv', [['--nominal-pattern', 'nope'],
                                  ['--real', '--nominal-pattern', 'alt'],
                                  ['--center', '1']])
def test_bad_syntax_is_an_argparse_error(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert 'singularity_map: error:' in capsys.readouterr().err


def test_unwritable_output_exits_with_a_message(tmp_path, capsys):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    assert cli.main(['--output', str(blocker / 'out'), '--resolution-deg', '2']) == 1
    err = capsys.readouterr().err
    assert 'cannot write' in err and 'Traceback' not in err
