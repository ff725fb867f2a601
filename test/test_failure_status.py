"""Tests of nodes.failure_status: a simulator status against the previous one; the reports."""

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


NAMES = ('joint1', 'joint2', 'joint3')


def _switch(source='effort', braking=False):
    from types import SimpleNamespace

    detection = SimpleNamespace(joint=2, source=source, latency_steps=4, first_evidence=2.25)
    return SimpleNamespace(t=2.5, passive=(False, False, True), braking=braking,
                           detection=detection)


def test_the_failures_report_of_each_case():
    from robust_adaptive_control.nodes.failure_status import failures_report

    level, message, values = failures_report(NAMES, (), (False,) * 3, False, None)
    assert (level, message) == ('ok', 'all actuators working')
    assert values == {'failed_joints': '', 'passive_joints': '', 'switch_time': '',
                      'source': '', 'detection_latency_steps': '', 'braking': 'false'}
    level, message, values = failures_report(NAMES, (2,), (False, False, True), False,
                                             _switch())
    assert (level, message) == ('warn', 'failed: joint3; tracking with the underactuated law')
    assert values == {'failed_joints': 'joint3', 'passive_joints': 'joint3',
                      'switch_time': '2.500000000', 'source': 'effort',
                      'detection_latency_steps': '4', 'braking': 'false'}
    level, message, values = failures_report(NAMES, (2, 1), (False, True, True), True,
                                             _switch('notified', braking=True))
    assert (level, message) == ('error', 'failed: joint2, joint3; braking (no Cartesian task '
                                         'is safe)')
    assert values['failed_joints'] == 'joint2,joint3' and values['source'] == 'status'
    assert values['braking'] == 'true'


def test_the_switch_sentence_says_how_and_what_next():
    from robust_adaptive_control.nodes.failure_status import switch_sentence

    assert switch_sentence(_switch(), NAMES) == (
        'actuator of joint3 failed (detected from the applied effort, 4 step(s) after the '
        'first mismatch at t = 2.250 s); switched at t = 2.500 s, estimates kept; tracking '
        'with the underactuated law, passive joint3')
    assert switch_sentence(_switch('notified', braking=True), NAMES).endswith(
        '(notified by the simulator status); switched at t = 2.500 s, estimates kept; '
        'braking: no Cartesian task is safe for this split, the working joints are damped '
        'to rest')
