"""Tests of nodes.failure_status: a simulator status against the previous one."""

from robust_adaptive_control.nodes.failure_status import status_change
from robust_adaptive_control.nodes.failure_status import StatusChange

NONE = frozenset()


def test_a_new_failure_and_a_restore_are_told_apart():
    new = status_change(NONE, frozenset({2}), 100, 50, False)
    assert new == StatusChange(False, (), (2,), 100)
    back = status_change(frozenset({2}), NONE, 200, 100, True)
    assert back == StatusChange(False, (2,), (), 200)
    # Same list: no news; a status without a step keeps the last one.
    assert status_change(frozenset({1, 2}), frozenset({1, 2}), None, 300, True) == \
        StatusChange(False, (), (), 300)


def test_a_step_that_goes_back_with_failures_known_is_a_reset():
    # The simulator was reset: every actuator works again, so the listed joints are new.
    change = status_change(frozenset({2}), frozenset({1}), 5, 400, True)
    assert change == StatusChange(True, (), (1,), 5)
    # No failure known: a step going back is nothing to undo.
    assert status_change(NONE, NONE, 5, 400, False) == StatusChange(False, (), (), 5)
    # Failures detected by the law alone (nothing listed yet) are undone by a reset too.
    assert status_change(NONE, NONE, 5, 400, True).reset
