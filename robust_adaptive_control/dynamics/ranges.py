"""
Physical ranges of the plant data, checked by the parameter classes (refused with the range).

From a millimetre-scale micro-manipulator to a 100 m crane, from a gram to 100 t. Outside them
the data are not a manipulator, and double precision starts to lose the small terms of the
dynamics next to the large ones (``m l^2`` would span more than 20 decades). The bound that
depends on the integration step is in :mod:`robust_adaptive_control.dynamics.resolution`.
"""

from __future__ import annotations

# (low, high, unit) per datum; inclusive. Friction may be 0.
ARM_RANGES = {
    'lengths': (1e-3, 100.0, 'm'),
    'masses': (1e-3, 1e5, 'kg'),
    'inertias': (1e-10, 1e8, 'kg m^2'),
    'friction': (0.0, 1e4, 'N m s/rad'),
}
JOINT_RANGES = {
    'alpha0': (0.0, 1e6, '1/s^2'),
    'alpha1': (0.0, 1e4, '1/s'),
    'beta': (1e-6, 1e6, '1/(kg m^2)'),
    'f_v': (0.0, 1e4, 'N m s/rad'),
    'f_c': (0.0, 1e4, 'N m'),
}


def check_ranges(values: dict[str, tuple[float, ...] | float], ranges: dict, what: str) -> None:
    """
    Refuse a datum outside its range.

    :param values: name -> value or one value per joint.
    :param ranges: name -> (low, high, unit).
    :param what: what one entry of a per-joint value is ('link', 'joint'), for the reason.
    :raises ValueError: naming the datum, its value and the range.
    """
    for name, (low, high, unit) in ranges.items():
        value = values[name]
        items = value if isinstance(value, tuple) else (value,)
        for i, value in enumerate(items):
            if not low <= value <= high:
                where = f'{name}[{i}] ({what} {i + 1})' if isinstance(values[name], tuple) \
                    else name
                raise ValueError(f'{where} is {value:g} {unit}; it must be within [{low:g}, '
                                 f'{high:g}] {unit}')
