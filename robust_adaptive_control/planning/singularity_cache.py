"""
The singularity maps behind two caches: the last few in memory, every one on disk (npz).

:func:`get_singularity_map` is what planners and nodes call: memory, then the disk cache, then
:func:`..singularity.compute_singularity_map` (and the file written). A corrupt, foreign or
unwritable cache is ignored (the map is recomputed); it never raises for cache reasons. The
math is in :mod:`.singularity`; docs/planning.md has the measured costs.
"""

from __future__ import annotations

from collections import OrderedDict
import logging
import os
from pathlib import Path
import tempfile
import threading
import zipfile

import numpy as np
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning.singularity import bin_count
from robust_adaptive_control.planning.singularity import compute_singularity_map
from robust_adaptive_control.planning.singularity import DEFAULT_BIN_WIDTH
from robust_adaptive_control.planning.singularity import DEFAULT_EPS_D
from robust_adaptive_control.planning.singularity import DEFAULT_RESOLUTION_DEG
from robust_adaptive_control.planning.singularity import frozen_map
from robust_adaptive_control.planning.singularity import singularity_map_key
from robust_adaptive_control.planning.singularity import SingularityMap
from robust_adaptive_control.planning.singularity import validate_map_settings

CACHE_ENV = 'RAC_CACHE_DIR'
_MEMORY_CACHE_SIZE = 4
# What reading a truncated, corrupt or foreign npz file can raise: all mean 'recompute'.
_BROKEN_FILE = (OSError, ValueError, KeyError, IndexError, EOFError, zipfile.BadZipFile)

_logger = logging.getLogger(__name__)
_memory_cache: OrderedDict[str, SingularityMap] = OrderedDict()
_memory_lock = threading.Lock()  # nodes may ask from several executor threads


def cache_directory() -> Path:
    """
    Folder of the on-disk map cache.

    ``$RAC_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/robust_adaptive_control``, else
    ``~/.cache/robust_adaptive_control``.
    """
    override = os.environ.get(CACHE_ENV)
    if override:
        return Path(override)
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'robust_adaptive_control'


def _cache_file(key: str) -> Path:
    return cache_directory() / f'singularity_map_{key}.npz'


def _save(smap: SingularityMap) -> None:
    """Write atomically (temporary file, then rename); a failure only logs a warning."""
    folder = cache_directory()
    temporary = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, suffix='.tmp', delete=False) as handle:
            temporary = Path(handle.name)
            np.savez(handle, key=np.array(smap.key), axes=np.stack(smap.axes), g=smap.g,
                     singular=smap.singular, bin_classes=smap.bin_classes)
        temporary.chmod(0o644)  # mkstemp makes 0600; a cache may be shared by the user's tools
        os.replace(temporary, _cache_file(smap.key))
    except OSError as err:
        _logger.warning('could not write the singularity-map cache in %s (%s); '
                        'the map will be recomputed next time', folder, err)
        if temporary is not None:
            temporary.unlink(missing_ok=True)


def _load(params: PlanarArmParams, key: str, eps_d: float, resolution_deg: float,
          bin_width: float) -> SingularityMap | None:
    """Read the cached map; None if absent, unreadable or inconsistent."""
    path = _cache_file(key)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data['key']) != key:
                raise ValueError('key mismatch')
            axes = tuple(np.array(a) for a in data['axes'])
            g = np.array(data['g'], dtype=np.float32)
            singular = np.array(data['singular'], dtype=bool)
            classes = np.array(data['bin_classes'], dtype=np.int8)
        expected = (axes[0].size,) * (params.n - 1)
        if len(axes) != params.n - 1 or g.shape != expected or singular.shape != expected \
                or classes.shape != (bin_count(params, bin_width),):
            raise ValueError('array shapes do not match the arm')
    except _BROKEN_FILE as err:
        _logger.warning('ignoring the unreadable singularity-map cache file %s (%s)', path, err)
        return None
    return frozen_map(params, eps_d, resolution_deg, bin_width, axes, g, singular, classes)


def clear_memory_cache() -> None:
    """Forget the maps held in this process (the disk cache stays)."""
    with _memory_lock:
        _memory_cache.clear()


def get_singularity_map(params: PlanarArmParams, eps_d: float = DEFAULT_EPS_D,
                        resolution_deg: float = DEFAULT_RESOLUTION_DEG,
                        bin_width: float = DEFAULT_BIN_WIDTH,
                        use_disk_cache: bool = True) -> SingularityMap:
    """
    :func:`compute_singularity_map` behind an in-process cache and an on-disk npz cache.

    Looks in memory (the last few maps), then in :func:`cache_directory`, then computes and
    stores. A corrupt, foreign or unwritable cache is ignored (the map is recomputed); it never
    raises for cache reasons.

    :param use_disk_cache: False to use the in-process cache only.
    :return: the map (shared, read-only arrays).
    """
    eps_d, resolution_deg, bin_width = float(eps_d), float(resolution_deg), float(bin_width)
    validate_map_settings(params, eps_d, bin_width)
    key = singularity_map_key(params, eps_d, resolution_deg, bin_width)
    with _memory_lock:
        smap = _memory_cache.get(key)
    if smap is None and use_disk_cache:
        smap = _load(params, key, eps_d, resolution_deg, bin_width)
    if smap is None:
        smap = compute_singularity_map(params, eps_d, resolution_deg, bin_width)
        if use_disk_cache:
            _save(smap)
    with _memory_lock:
        _memory_cache[key] = smap
        _memory_cache.move_to_end(key)
        while len(_memory_cache) > _MEMORY_CACHE_SIZE:
            _memory_cache.popitem(last=False)
    return smap
