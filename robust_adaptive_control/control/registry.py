"""
Law name -> law object: the only place where the ``law`` and ``model`` strings are parsed.

``make_law('cartesian', 'arm', nominal=..., gains=..., real_params=..., estimates=..., dt=...)``,
``make_law('mrac', 'joint', gains=..., estimates=..., dt=...)``,
``make_law('pd', 'arm', nominal=...)`` and ``make_law('pd', 'joint')``. The keyword arguments are
those of the law's constructor; ``gains`` may be a Gains object or a mapping of its fields.
"""

from __future__ import annotations

import inspect
from typing import Any

from robust_adaptive_control.control.base import ControlLaw
from robust_adaptive_control.control.cartesian import CartesianLaw
from robust_adaptive_control.control.cartesian import CartesianLawNumpy
from robust_adaptive_control.control.failover import FailoverLaw
from robust_adaptive_control.control.mrac import MracLaw
from robust_adaptive_control.control.pd import PdArmLaw
from robust_adaptive_control.control.pd import PdJointLaw
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams

LAWS = ('cartesian', 'mrac', 'pd', 'failover')
MODELS = ('arm', 'joint')
COMBINATIONS = (('cartesian', 'arm'), ('pd', 'arm'), ('mrac', 'joint'), ('pd', 'joint'),
                ('failover', 'arm'))


def implied_model(name: str) -> str | None:
    """
    Return the model a law runs on when it exists for one model only, else None (``pd``).

    :raises ValueError: for an unknown law name.
    """
    if name not in LAWS:
        raise ValueError(f'unknown control law {name!r}; choose one of {list(LAWS)}')
    models = [model for law, model in COMBINATIONS if law == name]
    return models[0] if len(models) == 1 else None


def _arm_nominal(config: dict[str, Any]) -> PlanarArmParams:
    nominal = config.pop('nominal', None)
    if nominal is None:
        return nominal_arm('default', default_arm())
    if not isinstance(nominal, PlanarArmParams):
        raise ValueError(f'nominal must be PlanarArmParams (got {type(nominal).__name__})')
    return nominal


def make_law(name: str, model: str, **config: Any) -> ControlLaw:
    """
    Build a control law by name.

    :param name: ``'cartesian'``, ``'mrac'``, ``'pd'`` or ``'failover'`` (the Cartesian law that
        switches to the underactuated case when an actuator fails, 3-link arms).
    :param model: ``'arm'`` (planar arm) or ``'joint'`` (single space joint).
    :param config: constructor keywords of the law; for the arm laws ``nominal`` defaults to
        the nominal data of theory 4.1 (joint 3 passive). The Cartesian law uses the plain-float
        fast path for 3 links and the numpy implementation otherwise.
    :return: the law (see :class:`.ControlLaw`).
    :raises ValueError: for an unknown name or model, a combination that does not exist (e.g.
        ``'mrac'`` needs the model ``'joint'``) or invalid configuration.
    """
    if name not in LAWS:
        raise ValueError(f'unknown control law {name!r}; choose one of {list(LAWS)}')
    if model not in MODELS:
        raise ValueError(f'unknown model {model!r}; choose one of {list(MODELS)}')
    if (name, model) not in COMBINATIONS:
        needed = 'joint' if name == 'mrac' else 'arm'
        raise ValueError(f'the law {name!r} needs the model {needed!r} (got {model!r}); valid '
                         f'combinations: {[f"{a}/{b}" for a, b in COMBINATIONS]}')
    config = dict(config)
    if model == 'joint':
        cls = MracLaw if name == 'mrac' else PdJointLaw
        _check_keywords(cls, name, model, config)
        return cls(**config)
    nominal = _arm_nominal(config)
    if name == 'pd':
        cls = PdArmLaw
    elif name == 'failover':
        cls = FailoverLaw
    else:
        cls = CartesianLaw if nominal.n == 3 else CartesianLawNumpy
    _check_keywords(cls, name, model, config)
    return cls(nominal, **config)


def _check_keywords(cls: type, name: str, model: str, config: dict[str, Any]) -> None:
    allowed = [p for p in inspect.signature(cls.__init__).parameters
               if p not in ('self', 'nominal')]
    unknown = sorted(set(config) - set(allowed))
    if unknown:
        raise ValueError(f'unknown settings {unknown} for the {name!r} law on the {model!r} '
                         f'model; allowed: {allowed}')
