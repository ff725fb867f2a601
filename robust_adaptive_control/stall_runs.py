"""
Controller stalls simulated headless: the default arm, a controller silent for a while, a rejoin.

:func:`stall_run` steps the default arm (``arm_default``) with the Cartesian law behind the
late-state policy (:class:`.control.timing.LatePolicy`), and a controller that answers nothing
for ``stall`` s from ``stall_start``: meanwhile the plant gets the simulator's command-timeout
brake, ``tau = -brake_gain q'`` on the actuated joints, from the first silent step (a coarse
model of ``command_timeout``). The first state after the stall is a ``resume``. The law has the
controller node's torque limit (50 N m per joint, config/controller.yaml).
:func:`recovery` gives the three stall figures of the demo's stall aims (docs/demo.md): the
peak torque and joint rate after the resume and the time until the tip stays under 1 cm. The
headless twin of the DDS stall runs (tests and ``benchmarks/bench_stall.py --headless``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from robust_adaptive_control.control import timing
from robust_adaptive_control.control.timing import LatePolicy
from robust_adaptive_control.control.timing import TimingSettings
from robust_adaptive_control.control.timing import TimingVerdict
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.scenarios import build_law
from robust_adaptive_control.scenarios import build_plant
from robust_adaptive_control.scenarios import build_reference
from robust_adaptive_control.scenarios import get_scenario

DT = 1e-3
TORQUE_LIMIT = 50.0  # N m per joint, the controller node's default saturation
BRAKE_GAIN = 2.0  # N m s/rad, the simulator's default timeout_brake_gain
BACK_UNDER = 0.01  # m


def stall_run(stall_start: float, stall: float = 2.0, after: float = 3.0,
              brake_gain: float = BRAKE_GAIN, policy: bool = True,
              settings: TimingSettings | None = None) -> tuple[dict[str, np.ndarray], float]:
    """
    Run the default arm headless with a controller silent for ``stall`` s from ``stall_start``.

    :param after: simulated time after the resume (s).
    :param policy: answer the first state after the stall as a ``resume`` (the rejoin); False
        answers it as if nothing happened (the behaviour without the rule).
    :param settings: the late-state settings (default: the defaults at ``DT``; their
        ``rejoin_plan`` chooses the planned or the plain blend).
    :return: per step ``t``, ``tau`` (commands), ``qd``, ``err`` (tip error against the
        planned reference, m) and ``theta`` (the estimates), and the resume time (s).
    """
    scenario = get_scenario('arm_default')
    law, plant, reference = build_law(scenario), build_plant(scenario), build_reference(scenario)
    law.set_gains({'torque_limit': (TORQUE_LIMIT, TORQUE_LIMIT)})
    late = LatePolicy(law, settings or TimingSettings(dt=DT))
    n = plant.n
    active = scenario.real.active
    stalled = range(round(stall_start / DT), round((stall_start + stall) / DT))
    resume = stalled.stop
    out: dict[str, list[Any]] = {'t': [], 'tau': [], 'qd': [], 'err': [], 'theta': []}
    for k in range(round((stall_start + stall + after) / DT)):
        x = plant.x
        q, qd = tuple(x[:n]), tuple(x[n:])
        t = plant.t
        if k in stalled:
            command = tuple(-brake_gain * qd[j] for j in active)
        else:
            kind = timing.RESUME if (k == resume and policy) else timing.FRESH
            verdict = TimingVerdict(kind, 0.0, len(stalled) if k == resume else 0)
            _, command = late.answer(verdict, t, q, qd, reference,
                                     lambda ref, t=t, q=q, qd=qd: law.step(t, q, qd, ref))
        p = planar_arm.forward_kinematics(scenario.real, np.asarray(q))
        out['t'].append(t)
        out['tau'].append(command)
        out['qd'].append(qd)
        out['err'].append(float(np.hypot(*(p - np.asarray(reference(t)[0])))))
        out['theta'].append(law.estimates.theta_hat)
        plant.step(command)
    return {key: np.asarray(value) for key, value in out.items()}, resume * DT


def recovery(run: dict[str, np.ndarray], resume: float) -> tuple[float, float, float]:
    """
    Return the peak ``|tau|`` and ``|q'|`` after the resume, and the time to stay under 1 cm.

    The last is ``inf`` when the tip is not under 1 cm at the end of the run.
    """
    after = run['t'] >= resume
    err = run['err'][after]
    above = np.flatnonzero(err >= BACK_UNDER)
    back = 0.0 if not len(above) else (math.inf if above[-1] == len(err) - 1
                                       else run['t'][after][above[-1] + 1] - resume)
    return float(np.abs(run['tau'][after]).max()), float(np.abs(run['qd'][after]).max()), back
