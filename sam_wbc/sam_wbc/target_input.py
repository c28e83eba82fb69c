"""The EE-target input of sam-wbc: the targets of ``ee/target_pose`` on their way to the controller.

:class:`TargetInput` takes each target (geometry_msgs/PoseStamped in frame ``hook``) through, in
order:

- on simulation time, its step: a target stamped later than the current state (a trajectory
  publishing ahead) waits for the first state at or after its stamp (:meth:`TargetInput.apply_due`);
  one that arrives after that state is applied at once and counted (:attr:`TargetInput.late`);
- the checks of the controller (:meth:`sam_wbc.controller.WholeBodyController.check_target`): a
  wrong frame or a non-finite pose is rejected through the node's ``reject``, a target beyond the
  reach projected onto the reach sphere and counted (:attr:`TargetInput.projected`);
- the stream's velocity (:class:`sam_wbc.target_velocity.TargetVelocity`);
- after a start or a hold, the bounded-speed approach from the hold pose
  (:class:`sam_wbc.target_ramp.TargetRamp`), advanced before each step (:meth:`TargetInput.advance`).

The node owns one and calls it. It calls no rclpy API: the logger comes in from the node.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import FrameError, WbcError
from .wbc_messages import TARGET_FRAME

if TYPE_CHECKING:
    from geometry_msgs.msg import PoseStamped

    from .controller import WholeBodyController
    from .target_ramp import TargetRamp
    from .target_velocity import TargetVelocity


class TargetInput:
    """The EE targets, their checks, their velocity and the approach after a hold (module doc)."""

    def __init__(self, controller: WholeBodyController, ramp: TargetRamp, velocity: TargetVelocity, *,
                 sim: bool, throttle_s: float, shoulder: Callable[[], np.ndarray | None],
                 reject: Callable[[str, Exception | str], None], logger: Any) -> None:
        """``shoulder``: the shoulder position of the last step (None before the first);
        ``reject``: the node's count of rejected inputs."""
        self.controller = controller
        #: after a start or a hold, a far first target is approached at a bounded speed
        self.ramp = ramp
        #: the EE target stream's velocity, tracked by the controller (target_velocity_feedforward)
        self.velocity = velocity
        self._sim = sim
        self._shoulder, self._reject, self._log = shoulder, reject, logger
        self.throttle = throttle_s  #: minimum period of repeated warnings [s]
        self.goal: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None = None  # the ramp's target
        self.hold_latched = False  # a step has latched the hold pose (the ramp's start) since the last hold
        self.projected = 0  # targets projected onto the reach sphere
        #: sim time: targets stamped ahead of the state, applied at the first state at or after
        #: their stamp (stamp order); a target that arrives after its stamp is applied at once, counted
        self.ahead: list[tuple[int, int, Any]] = []
        self.late = 0
        self.state_ns = -1  # stamp of the last joint state stepped on

    def on_message(self, msg: PoseStamped) -> None:
        """A target from ee/target_pose."""
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self._sim and stamp_ns > self.state_ns:
            # sim time: a target for a later step (a trajectory publishes ahead), applied there
            bisect.insort(self.ahead, (stamp_ns, id(msg), msg), key=lambda e: e[:2])
            return
        if self._sim and stamp_ns > 0 and stamp_ns < self.state_ns:
            self.late += 1  # arrived after the step it was for: applied at once
        self._apply(msg)

    def apply_due(self, state_ns: int) -> None:
        """Sim time: the step on the state stamped ``state_ns``; the targets stamped up to it apply now."""
        self.state_ns = state_ns
        while self.ahead and self.ahead[0][0] <= state_ns:
            self._apply(self.ahead.pop(0)[2])

    def _apply(self, msg: PoseStamped) -> None:
        try:
            if msg.header.frame_id != TARGET_FRAME:
                raise FrameError(msg.header.frame_id, TARGET_FRAME)
            p, o = msg.pose.position, msg.pose.orientation
            checked = self.controller.check_target([p.x, p.y, p.z], [o.x, o.y, o.z, o.w], self._shoulder())
        except WbcError as exc:
            self._reject('target pose', exc)
            return
        if checked.projected:
            self.projected += 1
            self._log.warning(
                f'target [{p.x:.3f}, {p.y:.3f}, {p.z:.3f}] m is {checked.distance:.3f} m from the shoulder, beyond '
                f'ee_max_reach {self.controller.config.ee_max_reach} m: projected onto the reach sphere',
                throttle_duration_sec=self.throttle)
        stamp = msg.header.stamp
        stamp_s = stamp.sec + stamp.nanosec * 1e-9
        velocity = self.velocity.update(stamp_s, checked.position, checked.rotation)
        if self.ramp.engaged:
            self.controller.set_ee_target(checked.position, checked.rotation, velocity)
        else:  # after a start or a hold: approached from the hold pose at a bounded speed (advance)
            self.goal = (checked.position, checked.rotation, velocity)

    def advance(self, dt: float) -> None:
        """Before a step: move the tracked EE target toward the latest target (sam_wbc.target_ramp)."""
        if self.goal is None:
            return
        ramp = self.ramp
        if not ramp.started:
            if not self.hold_latched:
                return  # this step latches the hold pose (the measured EE pose): the approach starts there
            ramp.start(self.controller.ee_task.target_position, self.controller.ee_task.target_rotation)
        position, rotation, velocity = self.goal
        r = ramp.advance(position, rotation, velocity, dt)
        self.controller.set_ee_target(r.position, r.rotation, r.velocity)
        if r.engaged:
            self.goal = None

    def hold(self) -> None:
        """Freeze the EE target at the pose measured at the next step; later targets are approached."""
        self.controller.request_hold()
        self.ramp.hold()
        self.goal = None
        self.hold_latched = False
