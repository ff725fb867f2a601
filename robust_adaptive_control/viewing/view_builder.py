"""
The view of a run from its messages: the newest of each, turned into a frame when one is due.

:class:`ViewBuilder` is fed the values of the run's topics (already read from their messages)
and builds the :class:`.scene.SceneFrame` and the signal record (:mod:`.signals`) of the newest
state. The viewer node feeds it live, sampled at the display rate; ``view_bag`` feeds it every
message of a bag in log order and asks for a frame at the same rate of simulation time: one
code for both, so a bag replays the view the live run showed. Plain Python, no ROS.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import replace
from typing import Any

from robust_adaptive_control.units import NS_PER_S
from robust_adaptive_control.viewing import signals
from robust_adaptive_control.viewing.scene import arm_frame
from robust_adaptive_control.viewing.scene import joint_frame
from robust_adaptive_control.viewing.scene import MODELS
from robust_adaptive_control.viewing.scene import path_from_lines
from robust_adaptive_control.viewing.scene import PlannedPath
from robust_adaptive_control.viewing.scene import SceneFrame
from robust_adaptive_control.viewing.scene import TipTrace


@dataclass(frozen=True)
class ViewSetup:
    """
    What is drawn.

    :param model: ``'arm'`` or ``'joint'``.
    :param lengths: link lengths of the arm (m); unused for the joint.
    :param passive: passive mask of the arm.
    :param joint_names: the joints drawn, in joint order (one for the joint).
    :param trace_time: simulation time of tip trace kept (s).
    """

    model: str
    lengths: tuple[float, ...]
    passive: tuple[bool, ...]
    joint_names: tuple[str, ...]
    trace_time: float

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {', '.join(MODELS)} (got {self.model!r})")
        n = 1 if self.model == 'joint' else len(self.lengths)
        if len(self.joint_names) != n:
            raise ValueError(f'{n} joint names are needed for the {self.model} '
                             f'(got {list(self.joint_names)})')


class ViewBuilder:
    """
    The newest state, controller signals, loop status and path of a run, and their frame.

    :param setup: what is drawn.
    """

    def __init__(self, setup: ViewSetup) -> None:
        self.setup = setup
        self.trace = TipTrace(setup.trace_time)
        self.state: tuple[int, tuple[float, ...], tuple[float, ...], tuple[float, ...]] | None
        self.state = None
        self.controller: dict[str, float] = {}
        self.status: dict[str, str] = {}
        self.failed: tuple[int, ...] = ()
        self.path: PlannedPath | None = None

    def set_trace_time(self, seconds: float) -> None:
        """Keep ``seconds`` of trace from now on (the points so far are dropped)."""
        self.setup = replace(self.setup, trace_time=float(seconds))
        self.trace = TipTrace(seconds)

    def on_state(self, stamp_ns: int, names: Sequence[str], q: Sequence[float],
                 qd: Sequence[float], effort: Sequence[float]) -> None:
        """
        Take a ``joint_states`` message's values; joints in any order are put in joint order.

        :raises ValueError: the stamp is negative, the names do not hold the joints drawn, or
            the positions are missing (the newest state is then unchanged).
        """
        if stamp_ns < 0:
            raise ValueError(f'a negative stamp ({stamp_ns} ns): not a simulation time')
        order = self.setup.joint_names
        names = tuple(names)
        if names != order:
            if len(q) != len(names) or not set(order) <= set(names):
                raise ValueError(f'names {list(names)} with {len(q)} positions do not hold the '
                                 f'joints drawn {list(order)}')
            index = [names.index(name) for name in order]
            q = tuple(q[i] for i in index)
            qd = tuple(qd[i] for i in index) if len(qd) == len(names) else ()
            effort = tuple(effort[i] for i in index) if len(effort) == len(names) else ()
        elif len(q) != len(order):
            raise ValueError(f'{len(q)} positions for the joints {list(order)}')
        self.state = (int(stamp_ns), tuple(q), tuple(qd), tuple(effort))

    def on_signals(self, names: Sequence[str], values: Sequence[float]) -> None:
        """Take a ``controller/state`` message: the law's signals by name."""
        self.controller = dict(zip(names, values, strict=False))

    def on_status(self, values: Mapping[str, str],
                  failed: Sequence[int] | None = None) -> None:
        """
        Take a ``simulator/status`` message's values.

        :param failed: the 0-based failed joints it reports (None: unchanged).
        """
        self.status = dict(values)
        if failed is not None:
            self.failed = tuple(sorted(failed))

    def on_path(self, lines: Sequence[tuple[str, Sequence[Any], tuple[float, ...]]]) -> None:
        """Take a ``trajectory/path`` message's line strips (:func:`.scene.path_from_lines`)."""
        self.path = path_from_lines(lines)

    def frame(self) -> tuple[SceneFrame, dict[str, Any]] | None:
        """
        Build the frame and the record of the newest state; None before the first state.

        :raises ValueError: an angle of the newest state is not finite.
        """
        if self.state is None:
            return None
        stamp, q, qd, effort = self.state
        setup, controller = self.setup, self.controller
        t = stamp / NS_PER_S
        if setup.model == 'joint':
            name = setup.joint_names[0]
            frame = joint_frame(stamp, q[0], name, controller.get('thm'))
            record = signals.joint_record(t, name, q[0], effort[0] if effort else float('nan'),
                                          controller, self.status)
            return frame, record
        frame = arm_frame(stamp, setup.lengths, q, setup.joint_names, setup.passive,
                          failed=self.failed, target=signals.target_of(controller),
                          path=self.path)
        self.trace.add(stamp, frame.tip)
        frame = replace(frame, trace=self.trace.points())
        record = signals.arm_record(t, setup.joint_names, setup.passive, q, qd, effort,
                                    controller, self.status)
        return frame, record
