"""Law registry: the only place the law and model strings are parsed."""

import pytest
from robust_adaptive_control.control import registry
from robust_adaptive_control.control.base import ControlLaw
from robust_adaptive_control.control.base import StepResult
from robust_adaptive_control.control.cartesian import CartesianGains
from robust_adaptive_control.control.cartesian import CartesianLaw
from robust_adaptive_control.control.cartesian import CartesianLawNumpy
from robust_adaptive_control.control.mrac import MracLaw
from robust_adaptive_control.control.pd import PdArmLaw
from robust_adaptive_control.control.pd import PdJointLaw
from robust_adaptive_control.control.registry import make_law
from robust_adaptive_control.dynamics import planar_arm as pa


@pytest.mark.parametrize(('name', 'model', 'cls'), [
    ('cartesian', 'arm', CartesianLaw), ('pd', 'arm', PdArmLaw), ('mrac', 'joint', MracLaw),
    ('pd', 'joint', PdJointLaw)])
def test_make_law_builds_each_combination(name, model, cls):
    law = make_law(name, model)
    assert type(law) is cls
    assert law.name == name
    assert isinstance(law, ControlLaw)
    q = (0.1, 1.5, 1.0) if model == 'arm' else (0.1,)
    ref = ((lambda t: ((0.2, 0.0), (0.0, 0.0), (0.0, 0.0))) if model == 'arm'
           else (lambda t: (0.0, 0.0, 0.0)))
    res = law.step(0.0, q, (0.0,) * len(q), ref)
    assert isinstance(res, StepResult)
    assert len(res.command) == law.n_commands
    assert res.names == law.signal_names


def test_defaults_and_pass_through():
    law = make_law('cartesian', 'arm')
    assert law.nominal == pa.nominal_arm('default')
    custom = make_law('cartesian', 'arm', nominal=pa.nominal_arm('alt'), gains={'eps': 0.1},
                      real_params=pa.default_arm(), dt=2e-3, estimates=(0.1,) * 5)
    assert custom.gains == CartesianGains(eps=0.1)
    assert custom.dt == 2e-3 and custom.estimates.theta_hat == (0.1,) * 5
    assert make_law('mrac', 'joint', gains={'phi': 0.0}).gains.phi == 0.0


def test_general_arm_uses_numpy_law():
    four = pa.PlanarArmParams((0.4, 0.3, 0.3, 0.2), (0.2, 0.15, 0.15, 0.1),
                              (1.0, 0.8, 0.6, 0.3), (0.02, 0.01, 0.008, 0.001),
                              (False, True, False, True))
    assert type(make_law('cartesian', 'arm', nominal=four)) is CartesianLawNumpy


@pytest.mark.parametrize(('args', 'kwargs', 'message'), [
    (('mrac', 'arm'), {}, "the law 'mrac' needs the model 'joint'"),
    (('cartesian', 'joint'), {}, "the law 'cartesian' needs the model 'arm'"),
    (('lqr', 'arm'), {}, "unknown control law 'lqr'"),
    (('pd', 'robot'), {}, "unknown model 'robot'"),
    (('mrac', 'joint'), {'nominal': None}, r"unknown settings \['nominal'\]"),
    (('pd', 'joint'), {'gamma': 1.0}, r"unknown settings \['gamma'\]"),
    (('cartesian', 'arm'), {'nominal': 'default'}, 'nominal must be PlanarArmParams'),
    (('cartesian', 'arm'), {'gains': {'lam': -1.0}}, 'Lambda'),
])
def test_make_law_rejects(args, kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_law(*args, **kwargs)


def test_failover_law_for_a_fully_actuated_arm():
    from robust_adaptive_control.control.failover import FailoverLaw
    from robust_adaptive_control.dynamics.planar_arm import nominal_arm

    law = make_law('failover', 'arm', nominal=nominal_arm().with_passive((False,) * 3))
    assert isinstance(law, FailoverLaw) and law.n_commands == 3
    with pytest.raises(ValueError, match="needs the model 'arm'"):
        make_law('failover', 'joint')


def test_implied_model_is_the_only_model_of_a_law():
    assert {law: registry.implied_model(law) for law in registry.LAWS} == {
        'cartesian': 'arm', 'mrac': 'joint', 'pd': None, 'failover': 'arm'}
    with pytest.raises(ValueError, match="unknown control law 'lqr'"):
        registry.implied_model('lqr')
