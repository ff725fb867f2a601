"""
Tests of planning.singularity_cache: the in-memory and on-disk caches of the singularity maps.

Every test gets an empty disk cache in its tmp_path and an empty memory cache. The maps are
compared with what planning.singularity computes without any cache.
"""

import logging
import math

import numpy as np
import pytest
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning import singularity as sg
from robust_adaptive_control.planning import singularity_cache as sc

REAL = default_arm()
NOMINAL = nominal_arm('default')


pytestmark = pytest.mark.usefixtures('private_map_cache')  # conftest.py


def test_memory_and_disk_cache(tmp_path):
    first = sc.get_singularity_map(NOMINAL, resolution_deg=1.0)
    assert sc.get_singularity_map(NOMINAL, resolution_deg=1.0) is first
    files = list((tmp_path / 'cache').glob('singularity_map_*.npz'))
    assert [f.name for f in files] == [f'singularity_map_{first.key}.npz']
    sc.clear_memory_cache()
    loaded = sc.get_singularity_map(NOMINAL, resolution_deg=1.0)
    assert loaded is not first
    assert loaded.key == first.key and loaded.nonsingular_radius == first.nonsingular_radius
    for name in ('g', 'singular', 'bin_classes'):
        assert np.array_equal(getattr(loaded, name), getattr(first, name))
    assert np.array_equal(loaded.axes[0], first.axes[0])
    assert not loaded.g.flags.writeable


def test_cache_is_keyed(tmp_path):
    base = sc.get_singularity_map(NOMINAL, resolution_deg=1.0)
    looser = sc.get_singularity_map(NOMINAL, eps_d=1.0, resolution_deg=1.0)
    assert looser.key != base.key and looser.eps_d == 1.0
    assert looser.singular.sum() > base.singular.sum()
    assert looser.nonsingular_radius < base.nonsingular_radius
    assert len(list((tmp_path / 'cache').glob('*.npz'))) == 2
    keys = {sg.singularity_map_key(NOMINAL, resolution_deg=1.0),
            sg.singularity_map_key(NOMINAL, resolution_deg=0.5),
            sg.singularity_map_key(REAL, resolution_deg=1.0),
            sg.singularity_map_key(NOMINAL.with_passive((False, False, False)), 1e-2, 1.0)}
    assert len(keys) == 4
    # Friction does not enter M or J, so it does not change the key.
    rubbing = PlanarArmParams(lengths=NOMINAL.lengths, com=NOMINAL.com, masses=NOMINAL.masses,
                              inertias=NOMINAL.inertias, passive=NOMINAL.passive,
                              friction=(0.1, 0.1, 0.1))
    assert sg.singularity_map_key(rubbing) == sg.singularity_map_key(NOMINAL)


def test_corrupt_cache_file_is_recomputed(tmp_path, caplog):
    key = sg.singularity_map_key(NOMINAL, resolution_deg=1.0)
    folder = tmp_path / 'cache'
    folder.mkdir()
    (folder / f'singularity_map_{key}.npz').write_bytes(b'not a zip file at all')
    with caplog.at_level(logging.WARNING):
        smap = sc.get_singularity_map(NOMINAL, resolution_deg=1.0)
    assert 'unreadable' in caplog.text
    assert math.isclose(smap.nonsingular_radius, 0.49)
    sc.clear_memory_cache()
    assert np.array_equal(sc.get_singularity_map(NOMINAL, resolution_deg=1.0).g, smap.g)


def test_foreign_cache_file_is_recomputed(tmp_path):
    # A valid npz with the wrong key inside (e.g. copied by hand) is not trusted.
    key = sg.singularity_map_key(NOMINAL, resolution_deg=2.0)
    other = sg.compute_singularity_map(REAL, resolution_deg=2.0)
    folder = tmp_path / 'cache'
    folder.mkdir()
    np.savez(folder / f'singularity_map_{key}.npz', key=np.array(other.key),
             axes=np.stack(other.axes), g=other.g, singular=other.singular,
             bin_classes=other.bin_classes)
    smap = sc.get_singularity_map(NOMINAL, resolution_deg=2.0)
    assert smap.key == key
    assert np.array_equal(smap.g, sg.compute_singularity_map(NOMINAL, resolution_deg=2.0).g)


def test_unwritable_cache_does_not_crash(tmp_path, monkeypatch, caplog):
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a folder')
    monkeypatch.setenv(sc.CACHE_ENV, str(blocker / 'cache'))
    with caplog.at_level(logging.WARNING):
        smap = sc.get_singularity_map(NOMINAL, resolution_deg=2.0)
    assert 'could not write' in caplog.text
    assert smap.nonsingular_radius > 0.4


def test_cache_directory_resolution(tmp_path, monkeypatch):
    monkeypatch.setenv(sc.CACHE_ENV, str(tmp_path / 'x'))
    assert sc.cache_directory() == tmp_path / 'x'
    monkeypatch.delenv(sc.CACHE_ENV)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    assert sc.cache_directory() == tmp_path / 'xdg' / 'robust_adaptive_control'
    monkeypatch.delenv('XDG_CACHE_HOME')
    monkeypatch.setenv('HOME', str(tmp_path / 'home'))
    assert sc.cache_directory() == tmp_path / 'home' / '.cache' / 'robust_adaptive_control'


def test_memory_only_cache_writes_nothing(tmp_path):
    smap = sc.get_singularity_map(NOMINAL, resolution_deg=2.0, use_disk_cache=False)
    assert sc.get_singularity_map(NOMINAL, resolution_deg=2.0, use_disk_cache=False) is smap
    assert not (tmp_path / 'cache').exists()


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match='eps_d'):
        sc.get_singularity_map(NOMINAL, eps_d=-1.0)
    with pytest.raises(ValueError, match='eps_d'):
        sg.compute_singularity_map(NOMINAL, eps_d=math.nan)
    with pytest.raises(ValueError, match='bin width'):
        sg.compute_singularity_map(NOMINAL, bin_width=0.0)


def test_failed_write_leaves_no_temporary_file(tmp_path, monkeypatch, caplog):
    def full_disk(*args, **kwargs):
        raise OSError(28, 'No space left on device')

    monkeypatch.setattr(np, 'savez', full_disk)
    with caplog.at_level(logging.WARNING):
        smap = sc.get_singularity_map(NOMINAL, resolution_deg=2.0)
    assert 'No space left' in caplog.text and smap.g.shape == (181, 181)
    assert list((tmp_path / 'cache').iterdir()) == []


def test_memory_cache_keeps_the_latest_maps():
    maps = [sc.get_singularity_map(NOMINAL, eps_d=eps, resolution_deg=5.0, use_disk_cache=False)
            for eps in (0.01, 0.02, 0.03, 0.04, 0.05)]
    again = sc.get_singularity_map(NOMINAL, eps_d=0.05, resolution_deg=5.0, use_disk_cache=False)
    assert again is maps[-1]
    oldest = sc.get_singularity_map(NOMINAL, eps_d=0.01, resolution_deg=5.0, use_disk_cache=False)
    assert oldest is not maps[0] and np.array_equal(oldest.g, maps[0].g)
