"""PD baselines of docs/theory.md section 3.1."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.control.cartesian import CartesianLaw
from robust_adaptive_control.control.mrac import MracLaw
from robust_adaptive_control.control.pd import PdArmGains
from robust_adaptive_control.control.pd import PdArmLaw
from robust_adaptive_control.control.pd import PdJointGains
from robust_adaptive_control.control.pd import PdJointLaw
from robust_adaptive_control.dynamics import planar_arm as pa
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import SineParams

NOMINAL = pa.nominal_arm('default')
Q0 = (-2.58014, 2.10548, 1.57080)


def sine(t):
    """Return the default joint command r = sin(0.05 pi t) and its derivatives."""
    return sine_reference(SineParams(), t)


def test_arm_pd_matches_formula():
    # tau_a = Dhat_a^{-1} (-(K + Lambda) e' - K Lambda e): no p_d'', no bhat, no robust term.
    rng = np.random.default_rng(11)
    law = PdArmLaw(NOMINAL, real_params=pa.default_arm())
    for _ in range(10):
        q = rng.uniform(-1.0, 1.0, 3) + np.array([0.0, 1.5, 0.0])
        qd = rng.uniform(-1.0, 1.0, 3)
        p_d, v_d, a_d = rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.3, 0.3, 2), rng.normal(size=2)
        sample = (tuple(p_d), tuple(v_d), tuple(a_d))
        res = law.step(0.0, tuple(q), tuple(qd), lambda t, s=sample: s)
        e = pa.forward_kinematics(NOMINAL, q) - p_d
        ed = pa.jacobian(NOMINAL, q) @ qd - v_d
        tau = np.linalg.solve(pa.decoupling_matrix(NOMINAL, q), -20.0 * ed - 100.0 * e)
        assert_allclose(res.command, tau, rtol=1e-11, atol=1e-12)
        assert math.isfinite(res.signals['mismatch'])


def test_arm_pd_equals_cartesian_law_without_feedforward_bias_and_robust_term():
    # At rest (b = 0 when q' = 0) with p_d'' = 0 and the robust term off the two laws agree.

    def ref(t):
        return (0.3, -0.1), (0.1, 0.0), (0.0, 0.0)

    pd = PdArmLaw(NOMINAL).step(0.0, Q0, (0.0, 0.0, 0.0), ref)
    cart = CartesianLaw(NOMINAL, {'robust': False}).step(0.0, Q0, (0.0, 0.0, 0.0), ref)
    assert_allclose(pd.command, cart.command, rtol=1e-12)


def test_arm_pd_guard_limits_and_gains():
    law = PdArmLaw(NOMINAL, PdArmGains(torque_limit=0.2))
    res = law.step(0.0, Q0, (0.0, 0.0, 0.0), lambda t: ((0.3, 0.1), (0.0, 0.0), (0.0, 0.0)))
    assert res.saturated and max(abs(v) for v in res.command) == pytest.approx(0.2)
    singular = law.step(0.0, (0.2, 0.0, 0.4), (0.0, 0.0, 0.0),
                        lambda t: ((1.0, 0.3), (0.0, 0.0), (0.0, 0.0)))
    assert singular.singular
    law.set_gains({'k': (1.0, 1.0)})
    assert law.gains.k == (1.0, 1.0)
    law.reset()
    with pytest.raises(ValueError, match='unknown gain names'):
        law.set_gains({'gamma': 1.0})
    with pytest.raises(ValueError, match='Lambda'):
        PdArmGains(lam=(0.0, 1.0))


def test_joint_pd_formula_and_reference_model():
    law = PdJointLaw()
    mrac = MracLaw()
    for k in range(300):
        t = k * 1e-3
        th, w = 0.1 * math.sin(t), 0.1 * math.cos(t)
        res = law.step(t, (th,), (w,), sine)
        ref_mrac = mrac.step(t, (th,), (w,), sine)
        # Same reference-model trajectory as the MRAC, u = -k_p e - k_d e'.
        assert res.signals['thm'] == ref_mrac.signals['thm']
        e, ed = th - res.signals['thm'], w - res.signals['thm_d']
        assert res.command[0] == pytest.approx(-5.0 * e - 0.6 * ed, rel=1e-12, abs=1e-15)


def test_joint_pd_reset_set_gains_and_limits():
    law = PdJointLaw({'torque_limit': 0.1})
    first = law.step(0.0, (1.0,), (0.0,), sine)
    assert first.saturated and first.command == (-0.1,)
    for k in range(1, 100):
        law.step(k * 1e-3, (1.0,), (0.0,), sine)
    law.reset()
    assert law.step(0.0, (1.0,), (0.0,), sine) == first
    law.set_gains({'kp': 1.0, 'torque_limit': None})
    res = law.step(1e-3, (1.0,), (0.0,), sine)
    assert not res.saturated
    e, ed = res.signals['e'], res.signals['ed']
    assert res.command[0] == pytest.approx(-1.0 * e - 0.6 * ed)
    assert law.n_commands == 1 and law.name == 'pd' and not law.frozen


@pytest.mark.parametrize(('changes', 'message'), [
    ({'kp': -1.0}, 'k_p must be zero or positive'), ({'kd': -0.1}, 'k_d'),
    ({'a0': 0.0}, 'a0 must be positive'), ({'torque_limit': -1.0}, 'torque_limit'),
])
def test_joint_pd_validation(changes, message):
    with pytest.raises(ValueError, match=message):
        PdJointGains(**changes)
