"""Failure detector (also behind a realtime plant) and fail-over law: switch, layout, braking."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from robust_adaptive_control.control.base import ControlLaw
from robust_adaptive_control.control.cartesian import CartesianLaw
from robust_adaptive_control.control.cartesian import CartesianState
from robust_adaptive_control.control.failover import DetectorSettings
from robust_adaptive_control.control.failover import failover_signal_names
from robust_adaptive_control.control.failover import FailoverLaw
from robust_adaptive_control.control.failover import FailureDetector
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.failure_replan import ACTIONS
from robust_adaptive_control.scenarios import build_law
from robust_adaptive_control.scenarios import build_plant
from robust_adaptive_control.scenarios import build_reference
from robust_adaptive_control.scenarios import get_scenario

FULL = (False, False, False)
ACTUATED = (0, 1, 2)
Q0 = (-2.58014, 2.10548, 1.57080)  # theory 1.6 initial configuration
QD0 = (0.3, -0.2, 0.5)
THETA = (0.1, 0.2, 0.3, 0.4, 0.5)


def reference(t):
    return circle_reference(CircleParams(), t)


@pytest.fixture(scope='module')
def design():
    return nominal_arm('default').with_passive(FULL)


def make(design, **kwargs):
    kwargs.setdefault('estimates', THETA)
    return FailoverLaw(design, **kwargs)


# ---------------------------------------------------------------- detector


def test_healthy_joints_are_never_declared():
    det = FailureDetector(ACTUATED)
    for k in range(20):
        assert det.update(k * 1e-3, (1.0, -2.0, 0.5), (1.0, -2.0, 0.5)) == ()
    assert det.failed == set() and det.mismatch == (0.0, 0.0, 0.0)


def test_failure_is_declared_after_confirm_steps_mismatches():
    det = FailureDetector(ACTUATED, {'confirm_steps': 4})
    found = [det.update(k * 1e-3, (1.0, -2.0, 0.5), (1.0, -2.0, 0.0)) for k in range(1, 6)]
    assert [len(f) for f in found] == [0, 0, 0, 1, 0]
    (detection,) = found[3]
    assert detection.joint == 2 and detection.source == 'effort'
    assert detection.latency_steps == 4 and detection.t == pytest.approx(4e-3)
    assert detection.first_evidence == pytest.approx(1e-3)
    assert det.failed == {2} and det.mismatch == (0.0, 0.0, 0.5)


def test_inconclusive_samples_neither_count_nor_reset():
    det = FailureDetector(ACTUATED)  # confirm 3, min_effort 0.05 N m
    commands = (0.5, 0.01, 0.5, 0.5)  # the second sample asks for almost nothing
    found = [det.update(k * 1e-3, (1.0, 1.0, c), (1.0, 1.0, 0.0))
             for k, c in enumerate(commands, start=1)]
    assert [len(f) for f in found] == [0, 0, 0, 1]
    assert found[3][0].latency_steps == 4  # 4 commands lost since the first evidence


def test_a_consistent_sample_resets_the_count():
    det = FailureDetector(ACTUATED)
    applied = ((1.0, 1.0, 0.0), (1.0, 1.0, 0.0), (1.0, 1.0, 0.5), (1.0, 1.0, 0.0),
               (1.0, 1.0, 0.0))
    found = [det.update(k * 1e-3, (1.0, 1.0, 0.5), a) for k, a in enumerate(applied)]
    assert all(f == () for f in found) and det.failed == set()


def test_threshold_has_an_absolute_and_a_relative_part():
    # Joint 3 commanded c, applied a; joints 1 and 2 did what was asked. Tolerance
    # threshold + relative |c| = 0.02 + 0.05 |c| N m; an effort within threshold of zero counts
    # as zero (a failed actuator applies nothing).
    def declared(c, a, **settings):
        det = FailureDetector(ACTUATED, {'confirm_steps': 1, **settings})
        return len(det.update(0.0, (1.0, -2.0, c), (1.0, -2.0, a)))

    assert declared(1.0, 0.94) == 0  # |1.0 - 0.94| <= 0.07: consistent
    # 0.92 N m of 1.0 is no match, but the actuator produced torque: no evidence of a failure.
    assert declared(1.0, 0.92) == 0 and declared(1.0, 0.021) == 0
    assert declared(1.0, 0.02) == 1 and declared(1.0, -0.02) == 1  # zero, 1.0 asked
    # The relative part: with no min_effort, |c - 0| > 0.02 + 0.05 |c| from
    # |c| > 0.02 / (1 - 0.05) = 0.021053 N m on.
    edge = 0.02 / (1.0 - 0.05)
    assert declared(edge * 0.999, 0.0, min_effort=0.0) == 0
    assert declared(edge * 1.001, 0.0, min_effort=0.0) == 1


def test_a_plant_that_applied_nothing_is_not_a_failure():
    det = FailureDetector(ACTUATED, {'confirm_steps': 1})
    assert det.update(0.0, (1.0, -2.0, 0.5), (0.0, 0.0, 0.0)) == ()
    det.report(0)
    det.report(1)  # one working joint left: an all-zero sample is evidence again
    assert len(det.update(1e-3, (0.0, 0.0, 0.5), (0.0, 0.0, 0.0))) == 1


def test_report_restore_and_reset():
    det = FailureDetector(ACTUATED)
    detection = det.report(1, 2.0)
    assert detection.latency_steps == 0 and detection.source == 'notified'
    assert detection.t == 2.0 and det.failed == {1}
    assert det.report(1, 2.1) is None
    with pytest.raises(ValueError, match='joint 4 has no actuator'):
        det.report(3)
    det.restore(1)
    assert det.failed == set() and len(det.detections) == 1
    det.reset()
    assert det.detections == [] and det.mismatch == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(('field', 'value', 'match'), [
    ('relative', 1.0, 'relative must be below 1'),
    ('threshold', -0.1, 'threshold must be zero or positive'),
    ('confirm_steps', 0, 'confirm_steps must be a whole number'),
    ('confirm_steps', 1.5, 'confirm_steps must be a whole number'),
    ('confirm_steps', True, 'confirm_steps must be a whole number'),
    ('history', 0, 'history must be a whole number >= 1'),
])
def test_bad_detector_settings_are_refused(field, value, match):
    with pytest.raises(ValueError, match=match):
        DetectorSettings(**{field: value})


def test_a_late_or_held_command_is_no_failure():
    # A realtime plant applies the command of two steps before (the newest ones come late),
    # then holds sent[3] for three steps (sent[4..6] were dropped). Joint 3's command crosses
    # zero: sent[3] asked exactly 0 of it while the newest ask 0.2..0.4 N m. The efforts of
    # joints 1 and 2 reproduce sent[3] and no other command: joint 3 was asked nothing.
    det = FailureDetector(ACTUATED, {'confirm_steps': 1})  # any counted sample would declare
    sent = [(1.0 + 0.3 * k, -2.0 + 0.2 * k, (3 - k) / 10) for k in range(8)]
    applied = {2: sent[0], 3: sent[1], 4: sent[2], 5: sent[3], 6: sent[3], 7: sent[3]}
    for k, effort in applied.items():
        assert det.update(k * 1e-3, sent[k], effort, sent[k - 1::-1]) == ()
    assert det.failed == set() and applied[7][2] == 0.0


def test_a_failure_behind_a_late_command_is_still_found():
    sent = [(1.0 + 0.3 * k, -2.0 + 0.2 * k, 0.5 + 0.1 * k) for k in range(8)]
    det, blind = FailureDetector(ACTUATED), FailureDetector(ACTUATED)
    found = []
    for k in range(3, 8):
        old = sent[k - 3]
        effort = (old[0], old[1], 0.0)
        found += det.update(k * 1e-3, sent[k], effort, sent[k - 1::-1])
        # Without the older commands nothing says what was applied: no evidence either way.
        assert blind.update(k * 1e-3, sent[k], effort) == ()
    assert [d.joint for d in found] == [2] and found[0].latency_steps == 3


def test_no_matching_command_is_inconclusive():
    # Efforts that match none of the recent commands (an older one, or a foreign plant): the
    # detector cannot tell what was applied, so it neither counts nor resets.
    det = FailureDetector(ACTUATED, {'confirm_steps': 2, 'history': 3})
    sent = [(1.0, -2.0, 0.5), (1.1, -2.1, 0.6), (1.2, -2.2, 0.7)]
    assert det.update(1e-3, sent[0], (1.0, -2.0, 0.0)) == ()  # one mismatch counted
    assert det.update(2e-3, sent[2], (5.0, 5.0, 0.0), sent[1::-1]) == ()  # inconclusive
    (detection,) = det.update(3e-3, sent[2], (1.2, -2.2, 0.0), sent[1::-1])
    assert detection.joint == 2 and detection.latency_steps == 3


def test_the_plants_timeout_brake_is_no_evidence():
    # After its command timeout the simulator applies tau = -b q' on every working joint: small
    # near rest, equal to none of the commands, which all ask 0.5 N m or more of every joint.
    det = FailureDetector(ACTUATED, {'confirm_steps': 1})  # any counted sample would declare
    sent = [(0.5 + 0.01 * k, -0.8 - 0.01 * k, 0.6 + 0.01 * k) for k in range(50)]
    newest, earlier = sent[-1], sent[-2::-1]
    rates = ((0.004, -0.002, 0.001),  # near rest: every effort within 0.02 N m of zero
             (0.0, 0.3, -0.001),  # joint 2 still moving, joint 1 exactly at rest
             (1.2, 0.0, 0.0))  # only joint 1 moving
    for b in (0.5, 2.0, 5.0):
        for qd in rates:
            assert det.update(0.0, newest, tuple(-b * v for v in qd), earlier) == ()
    assert det.update(0.0, newest, (0.0, 0.0, 0.0), earlier) == ()  # or zero effort
    assert det.failed == set()
    # The same history with a real failure: joints 1 and 2 reproduce the newest command.
    (found,) = det.update(0.0, newest, (newest[0], newest[1], 0.0), earlier)
    assert found.joint == 2


def test_a_lone_non_zero_effort_is_judged_by_what_it_shows():
    # Joints 1 and 2 report exactly 0 (their late command asked nothing of them), joint 3 an
    # older command: joint 3 produced torque, and the command its effort reproduces asked
    # nothing of joints 1 and 2. Judged against the newest command (as a lone non-zero effort
    # used to be), joint 3 would fail.
    det = FailureDetector(ACTUATED, {'confirm_steps': 1})
    sent = [(0.0, 0.0, 0.3), (0.2, -0.1, 0.4), (0.4, -0.3, 0.5), (0.6, -0.5, 0.6)]
    for k in range(3):
        assert det.update(k * 1e-3, sent[3], sent[0], sent[2::-1]) == ()
    # Joint 3 the only working joint: its late effort is no failure; a near-zero one only when
    # every recent command asked for more than min_effort.
    det.report(0)
    det.report(1)
    assert det.update(3e-3, sent[3], (0.0, 0.0, 0.4), sent[2::-1]) == ()
    older = [(0.0, 0.0, 0.01), *sent[1:]]
    assert det.update(4e-3, older[3], (0.0, 0.0, 0.0), older[2::-1]) == ()
    assert [d.joint for d in det.update(5e-3, sent[3], (0.0, 0.0, 0.0), sent[2:0:-1])] == [2]


def test_the_first_samples_after_a_stall_are_no_evidence():
    # 50 commands as the circle's at t = 2.5 s (joints 1 and 3 carry about 0.02 N m, joint 2
    # 0.34 N m), then the controller stalls for 2 s: the plant holds the last one until its
    # timeout, then brakes the arm nearly to rest. On resuming, the controller's newest command
    # is 2 s old and the efforts are brake torques within a tolerance of joints 1 and 3's
    # commands; its new commands reach the plant late: until then the plant brakes, then
    # applies the first one it got, held while the newer ones are late.
    det = FailureDetector(ACTUATED, {'confirm_steps': 1})  # any counted sample would declare
    sent = [(0.025 + 3e-4 * k, -0.34 + 1e-4 * k, -0.019 - 1e-4 * k) for k in range(50)]
    for k in range(50):
        assert det.update(k * 1e-3, sent[k], sent[k], sent[:k][::-1]) == ()
    b = 2.0
    brakes = [(-b * -0.005, -b * 0.002, -b * 0.004), (-b * -0.004, -b * 0.001, 0.0)]
    for effort in brakes:  # the newest command is still the one from before the stall
        assert det.update(2.05, sent[-1], effort, sent[-2::-1]) == ()
    fresh = [(3.0 - 0.1 * k, 2.0 + 0.1 * k, -1.0) for k in range(5)]  # the reference moved on
    for k in range(1, 5):
        history = [*fresh[k - 1::-1], *sent[::-1]]
        effort = brakes[0] if k < 3 else fresh[0]
        assert det.update(2.05 + k * 1e-3, history[0], effort, history[1:]) == ()
    assert det.failed == set()


def test_values_shared_by_several_commands_tell_nothing():
    # Joints 1 and 2 clipped at the torque limit: every recent command has (10, -10) there, and
    # so may older ones; joint 3's near-zero effort may come from one of those.
    det = FailureDetector(ACTUATED, {'confirm_steps': 1})
    sent = [(10.0, -10.0, 1.0 + 0.1 * k) for k in range(5)]
    for k in range(1, 5):
        assert det.update(k * 1e-3, sent[k], (10.0, -10.0, 0.0), sent[k - 1::-1]) == ()
    # Joint 1 below the limit again: its value is that command's alone.
    sent.append((9.7, -10.0, 1.6))
    (found,) = det.update(5e-3, sent[5], (9.7, -10.0, 0.0), sent[4::-1])
    assert found.joint == 2


def test_a_lagging_plant_does_not_trip_the_law(design):
    # The fully actuated law on a plant that applies every command 5 steps late (realtime
    # start-up on a loaded machine): the commands change fast at the start, yet no switch.
    from robust_adaptive_control.dynamics.plant import ArmPlant

    plant = ArmPlant(nominal_arm('default').with_passive(FULL), Q0)
    law = make(design, estimates=None, prefetch=False)
    sent = [(0.0, 0.0, 0.0)] * 5
    for _ in range(300):
        state = plant.x
        result = law.step(plant.t, state[:3], state[3:], reference, effort=plant.applied)
        sent.append(result.command)
        plant.step(sent[-6])
    assert law.switches == [] and law.detector.failed == set()
    plant.fail_joint(1)
    for _ in range(100):
        state = plant.x
        result = law.step(plant.t, state[:3], state[3:], reference, effort=plant.applied)
        sent.append(result.command)
        plant.step(sent[-6])
    assert [sw.detection.joint for sw in law.switches] == [1]


# ---------------------------------------------------------------- a realtime plant

DT = 1e-3  # s: the failure scenarios' step
STALL = (1000, 2000)  # the controller stalls at step 1000 (t = 1 s) for 2 s; the plant runs on
MAX_DELAY = 80  # steps: beyond the simulator's command timeout and the 50-command history
DROP = 0.2  # share of the commands that never reach the plant
SIM_TIMEOUT = 20  # steps: the simulator's command_timeout (0.02 s)
OLD_TIMEOUT = 100  # steps: its earlier default (0.1 s): commands older than the history apply
SETTINGS = DetectorSettings()  # what the scenarios' law uses


class RealtimeLink:
    """
    A realtime simulator's handling of the commands, without ROS.

    As simulator_node's ``_on_command`` and ``_held_command``: each command answers the state
    it was computed from and arrives ``delay`` steps later, or never. The plant keeps the
    newest by the state it answers (older ones are ignored) and applies it while that state is
    less than ``timeout`` steps old, then zero (``brake`` None) or the damping brake
    ``-brake q'`` on every actuated joint; a failed joint gets nothing either way
    (:class:`ArmPlant`). ``ages``: per step, how many steps old the state answered by the
    applied command was (None: the timeout action).
    """

    def __init__(self, plant, timeout, brake):
        self.plant, self.timeout, self.brake = plant, timeout, brake
        self.flight = []  # (arrival step, answered step, command)
        self.held, self.answered = None, -1
        self.ages = []

    def send(self, command, delay):
        k = self.plant.k
        self.flight.append((k + delay, k, command))

    def step(self):
        plant, k = self.plant, self.plant.k
        for arrival, answered, command in self.flight:
            if arrival <= k and answered > self.answered:
                self.held, self.answered = command, answered
        self.flight = [m for m in self.flight if m[0] > k]
        if self.held is not None and k - self.answered < self.timeout:
            tau, age = self.held, k - self.answered
        elif self.brake is None:
            tau, age = (0.0,) * len(plant.actuated), None
        else:
            tau, age = tuple(-self.brake * plant.velocities[j] for j in plant.actuated), None
        self.ages.append(age)
        plant.step(tau)


def loaded_delays(rng, steps):
    """
    Give the delay (steps) of each command on a loaded machine.

    Bursts of 20..299 steps at one level: half of them in time (0), 30 % late within the
    command timeout (1..19), 20 % past it (20..80); each command 0..3 steps more, at most
    MAX_DELAY.
    """
    out = np.empty(steps, dtype=int)
    k = 0
    while k < steps:
        n = min(int(rng.integers(20, 300)), steps - k)
        u = rng.random()
        level = 0 if u < 0.5 else int(rng.integers(1, 20)) if u < 0.8 else int(
            rng.integers(20, MAX_DELAY + 1))
        out[k:k + n] = np.minimum(MAX_DELAY, level + rng.integers(0, 4, size=n))
        k += n
    return out


def realtime_run(seed, timeout, brake, steps, failure=None, in_time_from=None,
                 scenario='arm_failure_joint3'):
    """
    Run the scenario's fail-over law in closed loop with its plant through a realtime link.

    Fully actuated, 10 N m torque limit, default detector; :class:`RealtimeLink` between law
    and plant, the controller stalled over ``STALL``, 20 % of the commands dropped, the
    others late by :func:`loaded_delays`.

    :param failure: ``(joint, step)``: the actuator fails before that step (as scenarios.py).
    :param in_time_from: from this step on every command arrives at once.
    :return: ``law``, ``link``, ``sent`` (``(step, command)`` per law step) and ``naive``: the
        longest run of consecutive samples in which a check against the newest command only
        would count a mismatch on one joint (near-zero effort, the newest asks for more).
    """
    sc = get_scenario(scenario)
    law, plant, reference = build_law(sc), build_plant(sc), build_reference(sc)
    link = RealtimeLink(plant, timeout, brake)
    rng = np.random.default_rng(seed)
    delays, dropped = loaded_delays(rng, steps), rng.random(steps) < DROP
    s = SETTINGS
    sent, runs, naive = [], [0, 0, 0], 0
    for k in range(steps):
        if failure is not None and k == failure[1]:
            plant.fail_joint(failure[0])
        if not STALL[0] <= k < STALL[0] + STALL[1]:
            state, effort = plant.x, plant.applied
            if sent:
                for i, (c, a) in enumerate(zip(sent[-1][1], effort, strict=True)):
                    counts = (abs(a) <= s.threshold and abs(c) > s.min_effort
                              and abs(c - a) > s.threshold + s.relative * abs(c))
                    runs[i] = runs[i] + 1 if counts else 0
                naive = max(naive, *runs)
            switches = len(law.switches)
            result = law.step(plant.t, state[:3], state[3:], reference, effort=effort)
            if len(law.switches) != switches:
                reference = law.decision.reference
            sent.append((k, result.command))
            now = in_time_from is not None and k >= in_time_from
            if now or not dropped[k]:
                link.send(result.command, 0 if now else int(delays[k]))
        link.step()
    return SimpleNamespace(law=law, link=link, sent=sent, naive=naive)


@pytest.mark.parametrize(('seed', 'timeout', 'brake'), [
    (1, SIM_TIMEOUT, 2.0),  # the simulator's defaults
    (2, SIM_TIMEOUT, 0.5),  # the ends of the brake gains in use
    (3, SIM_TIMEOUT, 5.0),
    (4, OLD_TIMEOUT, 2.0),  # commands up to 99 steps old applied, beyond the history
    (5, SIM_TIMEOUT, None),  # zero effort on a timeout
])
def test_a_realtime_plant_never_trips_a_healthy_arm(seed, timeout, brake):
    steps = 6000  # 6 s, 4 s of them with the controller running
    run = realtime_run(seed, timeout, brake, steps)
    assert run.law.detector.detections == [] and run.law.switches == []
    # The run is no lockstep in disguise: late and held commands, timeouts (the stall alone
    # gives every step after its first `timeout` ones), and enough near-zero efforts where
    # the newest command asked for torque to declare a failure if judged against it alone.
    ages = run.link.ages
    assert sum(1 for a in ages if a) > 0  # applied a command of an older state
    held = sum(1 for a, b in zip(ages, ages[1:], strict=False) if a is not None and b == a + 1)
    assert held > 0  # the same command applied on consecutive steps
    assert ages.count(None) >= STALL[1] - timeout
    assert (max(a for a in ages if a is not None) >= SETTINGS.history) == (
        timeout > SETTINGS.history)
    assert run.naive >= SETTINGS.confirm_steps


def showing_bound(sent, joint, start, before):
    """
    Give the state by which a failure of ``joint`` must be declared, commands in time.

    Every command from step ``start`` on is applied in time; None if the commands sent before
    ``before`` do not reach the bound. A sample shows the failure when the command it applied asks
    ``|c| > min_effort`` and ``|c| > threshold + relative |c|`` of ``joint`` (which applied 0)
    and the non-zero value of another joint appears in none of the ``history - 1`` commands
    sent before (so the other joints' efforts name that command). The state after the
    ``confirm_steps``-th such command declares the failure at the latest.
    """
    s = SETTINGS
    commands = [c for _, c in sent]
    shown = 0
    for n, (k, c) in enumerate(sent):
        if k < start or k >= before:
            continue
        v = abs(c[joint])
        if v <= s.min_effort or v <= s.threshold + s.relative * v:
            continue
        window = commands[max(0, n - s.history + 1):n]
        if any(c[j] != 0.0 and all(w[j] != c[j] for w in window)
               for j in range(len(c)) if j != joint):
            shown += 1
            if shown == s.confirm_steps:
                return k + 1
    return None


@pytest.mark.parametrize(('joint', 'scenario', 'seed', 'timeout', 'brake'), [
    (2, 'arm_failure_joint3', 6, SIM_TIMEOUT, 2.0),
    (2, 'arm_failure_joint3', 7, OLD_TIMEOUT, 2.0),
    (2, 'arm_failure_joint3', 8, SIM_TIMEOUT, None),
    (1, 'arm_failure_joint2', 9, SIM_TIMEOUT, 2.0),
])
@pytest.mark.parametrize(('k_fail', 'in_time'), [
    (4000, 4500),  # fails amid the disturbances, in time 0.5 s later
    (2000, STALL[0] + STALL[1]),  # fails while the controller stalls, in time on resuming
])
def test_a_real_failure_behind_a_realtime_plant_is_detected(joint, scenario, seed, timeout,
                                                              brake, k_fail, in_time):
    run = realtime_run(seed, timeout, brake, in_time + 500, failure=(joint, k_fail),
                       in_time_from=in_time, scenario=scenario)
    (detection,) = run.law.detector.detections
    k_switch = round(detection.t / DT)
    assert detection.joint == joint and k_switch > k_fail
    bound = showing_bound(run.sent, joint, in_time, k_switch)
    assert bound is None or k_switch <= bound


# ---------------------------------------------------------------- the law


def test_layout_is_fixed_and_the_law_fits_the_protocol(design):
    law = make(design, prefetch=False)
    assert isinstance(law, ControlLaw) and law.n_commands == 3
    names = failover_signal_names(ACTUATED)
    assert law.signal_names == names and len(set(names)) == len(names)
    for name in ('tau_raw_2', 'failed_joint_2', 'effort_mismatch_0', 'switch_time',
                 'detection_latency_steps', 'path_ok', 'replan_action', 'braking'):
        assert name in names
    before = law.step(0.0, Q0, QD0, reference)
    law.report_failure(2, 0.0)
    after = law.step(1e-3, Q0, QD0, reference)
    assert before.names == after.names == names
    assert len(before.values) == len(after.values) == len(names)
    assert math.isnan(before.signals['switch_time']) and after.signals['switch_time'] == 1e-3


def test_before_a_failure_it_is_the_fully_actuated_cartesian_law(design):
    law = make(design, prefetch=False)
    plain = CartesianLaw(design, estimates=THETA)
    for k in range(5):
        t = k * 1e-3
        mine, ref = law.step(t, Q0, QD0, reference), plain.step(t, Q0, QD0, reference)
        assert mine.command == ref.command
        assert mine.values[:len(ref.values)] == ref.values
    assert law.estimates == plain.estimates


def test_switch_rebuilds_the_law_for_the_new_split_and_keeps_theta_hat(design):
    law = make(design, prefetch=False)
    for k in range(3):
        law.step(k * 1e-3, Q0, QD0, reference)
    theta = law.estimates
    assert theta != CartesianState(THETA)  # it has adapted
    assert law.report_failure(2, 3e-3) and not law.report_failure(2, 3e-3)
    result = law.step(3e-3, Q0, QD0, reference)
    # Independent: a fresh underactuated law (joint 3 passive) started from the same estimates.
    fresh = CartesianLaw(design.with_passive((False, False, True)), estimates=theta)
    expected = fresh.step(3e-3, Q0, QD0, reference)
    assert result.command == (*expected.command, 0.0)
    assert result.signals['theta_hat_0'] == theta.theta_hat[0]
    assert result.signals['tau_raw_2'] == 0.0 and result.signals['failed_joint_2'] == 1.0
    assert result.signals['detection_latency_steps'] == 0.0
    assert law.passive == (False, False, True) and law.estimates == fresh.estimates
    (switch,) = law.switches
    assert switch.theta_hat == theta.theta_hat and switch.decision is None
    assert not switch.braking and switch.t == 3e-3


def test_torque_limits_follow_the_slots(design):
    law = make(design, gains={'torque_limit': (0.1, 0.2, 0.3)}, prefetch=False)
    assert max(abs(c) for c in law.step(0.0, Q0, QD0, reference).command) <= 0.3
    law.report_failure(0)
    for k in range(1, 20):
        command = law.step(k * 1e-3, Q0, QD0, reference).command
        assert command[0] == 0.0 and abs(command[1]) <= 0.2 and abs(command[2]) <= 0.3
    law.set_gains({'torque_limit': (1.0, 0.05, 0.06)})
    command = law.step(0.02, Q0, QD0, reference).command
    assert abs(command[1]) <= 0.05 and abs(command[2]) <= 0.06


def test_frozen_reset_and_load_survive_the_switch(design):
    law = make(design, prefetch=False)
    law.frozen = True
    law.report_failure(2)
    for k in range(5):
        law.step(k * 1e-3, Q0, QD0, reference)
    assert law.estimates == CartesianState(THETA) and law.frozen
    law.frozen = False
    law.step(5e-3, Q0, QD0, reference)
    assert law.estimates != CartesianState(THETA)
    law.reset()
    assert law.estimates == CartesianState(THETA) and law.passive == (False, False, True)
    law.load_estimates((1.0,) * 5)
    assert law.estimates == CartesianState((1.0,) * 5)


def test_effort_detection_in_a_short_loop(design):
    law = make(design, prefetch=False)
    first = law.step(0.0, Q0, QD0, reference)
    applied = (first.command[0], first.command[1], 0.0)  # joint 3 applied nothing
    for k in range(1, 4):
        result = law.step(k * 1e-3, Q0, QD0, reference, effort=applied)
        applied = (result.command[0], result.command[1], 0.0)
        assert result.signals['failed_joint_2'] == (1.0 if k == 3 else 0.0)
    assert result.command[2] == 0.0 and result.signals['detection_latency_steps'] == 3.0
    assert result.signals['effort_mismatch_2'] > 0.05


def test_effort_detection_can_be_turned_off(design):
    law = make(design, detect_from_effort=False, prefetch=False)
    result = law.step(0.0, Q0, QD0, reference)
    for k in range(1, 10):
        effort = (result.command[0], result.command[1], 0.0)
        result = law.step(k * 1e-3, Q0, QD0, reference, effort=effort)
    assert law.switches == [] and result.signals['effort_mismatch_2'] > 0.05


def test_a_command_changed_before_sending_is_compared_as_sent(design):
    # The node may send another command than step returned (rate limited while rejoining after
    # a stall): its efforts reproduce no command the law knows, so they are no evidence of
    # anything unless the law is told what was sent.
    for told in (False, True):
        law = make(design, detector={'confirm_steps': 1}, prefetch=False)
        sent = tuple(0.5 * c for c in law.step(0.0, Q0, QD0, reference).command)
        if told:
            law.note_sent(sent)
        result = law.step(1e-3, Q0, QD0, reference, effort=(sent[0], sent[1], 0.0))
        assert result.signals['failed_joint_2'] == (1.0 if told else 0.0)
    with pytest.raises(ValueError, match='the command has 2 values'):
        law.note_sent((0.0, 0.0))


def test_a_repeated_or_older_stamp_is_not_compared(design):
    law = make(design, gains={'torque_limit': 5.0}, detector={'confirm_steps': 1},
               prefetch=False)
    law.step(1.0, Q0, QD0, reference)
    law.step(1.0, Q0, QD0, reference, effort=(0.0, 0.0, 9.0))  # same stamp: skipped
    law.step(0.5, Q0, QD0, reference, effort=(0.0, 0.0, 9.0))  # plant reset: skipped
    assert law.switches == []


def test_restore_and_clear_failures(design):
    law = make(design, prefetch=False)
    law.report_failure(1)
    law.step(0.0, Q0, QD0, reference)
    law.restore_joint(1)
    assert law.passive == FULL and law.step(1e-3, Q0, QD0, reference).command[1] != 0.0
    law.report_failure(2)
    law.step(2e-3, Q0, QD0, reference)
    law.clear_failures()
    result = law.step(3e-3, Q0, QD0, reference)
    assert law.switches == [] and law.passive == FULL
    assert math.isnan(result.signals['switch_time']) and result.signals['failed_joint_2'] == 0.0


def test_two_failures_leave_one_actuator_and_the_law_brakes(design):
    law = make(design, gains={'torque_limit': 0.1}, brake_gain=0.5, prefetch=False)
    law.report_failure(1)
    law.report_failure(2)
    qd = (0.4, -0.7, 0.9)
    result = law.step(0.0, Q0, qd, reference)
    assert law.braking and result.signals['braking'] == 1.0
    # tau_1 = -0.5 * 0.4 = -0.2 N m, clipped to the 0.1 N m limit; the failed slots get 0.
    assert result.command == (-0.1, 0.0, 0.0) and result.saturated
    assert result.signals['tau_raw_0'] == pytest.approx(-0.2)
    assert result.signals['theta_hat_4'] == THETA[4] and math.isnan(result.signals['rho'])
    p_d = reference(0.0)[0]
    assert result.signals['p_d_x'] == p_d[0] and math.isfinite(result.signals['e_x'])
    assert law.estimates == CartesianState(THETA)


def test_an_unsafe_reference_point_makes_the_law_brake_without_a_path(design):
    # Joint 2 failed: the 0.2 m circle is outside the nonsingular disc (0.08 m) of that split.
    law = make(design)
    law.report_failure(1)
    result = law.step(2.5, Q0, QD0, reference)
    assert law.braking and result.command == (-0.1 * QD0[0], 0.0, -0.1 * QD0[2])
    assert math.isnan(result.signals['path_ok']) and law.decision is None
    keep = make(design, policy='continue')
    keep.report_failure(1)
    assert not keep.step(2.5, Q0, QD0, reference).signals['braking']


def test_with_a_path_the_planner_decides(design):
    law = make(design, path=CircleParams())
    law.report_failure(2)
    result = law.step(2.5, Q0, QD0, reference)
    assert law.decision.action == 'continue' and result.signals['path_ok'] == 1.0
    assert result.signals['replan_action'] == ACTIONS.index('continue') and not law.braking
    law = make(design, path=CircleParams())
    law.report_failure(1)
    result = law.step(2.5, Q0, QD0, reference)
    assert law.decision.action == 'brake' and law.braking
    assert result.signals['replan_action'] == ACTIONS.index('brake')
    assert result.signals['path_ok'] == 0.0


def test_bad_law_settings_are_refused(design):
    with pytest.raises(ValueError, match="unknown failure policy 'hover'"):
        make(design, policy='hover')
    with pytest.raises(ValueError, match='brake_gain must be positive'):
        make(design, brake_gain=0.0)
    with pytest.raises(ValueError, match='has no actuator'):
        make(design, prefetch=False).report_failure(5)
    with pytest.raises(ValueError, match='blend_time must be positive'):
        make(design, blend_time=0.0)
    four = PlanarArmParams(lengths=(0.4,) * 4, com=(0.2,) * 4, masses=(1.0,) * 4,
                           inertias=(0.01,) * 4, passive=(False,) * 4)
    with pytest.raises(ValueError, match='needs a 3-link arm'):
        FailoverLaw(four)
