"""Tests of analysis.bag_alignment: values per stamp, held commands, arm signals, the stream."""


import numpy as np
from numpy.testing import assert_allclose
from robust_adaptive_control.analysis import bag_alignment
from robust_adaptive_control.dynamics import planar_arm
from support.run_bags import MS


def test_first_per_stamp_and_hold_last():
    rows = np.array([0, 10, 20, 30])
    stamps = np.array([10, 30, 10, 40])
    values = np.array([[1.0], [2.0], [3.0], [4.0]])
    assert_allclose(bag_alignment.first_per_stamp(rows, stamps, values)[:, 0],
                    [np.nan, 1.0, np.nan, 2.0])
    held = bag_alignment.hold_last(np.array([[np.nan], [1.0], [np.nan], [np.nan], [5.0]]))
    assert_allclose(held[:, 0], [0.0, 1.0, 1.0, 1.0, 5.0])


def test_mismatch_batch_matches_the_numpy_model():
    real, nominal = planar_arm.default_arm(), planar_arm.nominal_arm('reverse')
    q = np.random.default_rng(3).uniform(-np.pi, np.pi, size=(20, 3))
    expected = [np.linalg.norm(planar_arm.decoupling_matrix(real, qi)
                               @ np.linalg.inv(planar_arm.decoupling_matrix(nominal, qi))
                               - np.eye(2), 2) for qi in q]
    assert_allclose(bag_alignment.mismatch_batch(real, nominal, q), expected, rtol=1e-9)


def test_longest_non_decreasing_and_consistent_states():
    assert bag_alignment.longest_non_decreasing([]) == []
    assert bag_alignment.longest_non_decreasing([1, 2, 2, 0, 3]) == [0, 1, 2, 4]
    stamps = np.array([0, 1, 2, 10**12, 10**12 + 1, 3, 4, 5], dtype=np.int64) * MS
    logs = np.arange(stamps.size, dtype=np.int64) * MS
    assert bag_alignment.consistent_states(stamps, logs).tolist() == [
        True, True, True, False, False, True, True, True]

