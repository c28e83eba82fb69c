"""The platform-reference input of sam-wbc: the reference the controller steps on.

sam-admittance publishes x_p^des, xd_p^des, xdd_p^des on ``platform/reference``, stamped with the
stamp of the force whose admittance step produced it. :class:`ReferenceInput` takes each one
through, in order:

- the writer check (:class:`sam_node.ownership.SingleWriter`): while two writers send, every
  reference is refused;
- the finiteness and plausibility checks (:class:`sam_wbc.reference_check.ReferenceCheck`); a
  rejected reference is counted through the node's ``reject`` and the last good one is held;
- the latency compensation (:class:`sam_wbc.latency.ReferencePredictor`): the reference replayed
  over the forces sent after its stamp, which :meth:`ReferenceInput.sent` records;
- on simulation time, the wait of a joint state's step for the reference answering the last
  force sent (:meth:`ReferenceInput.must_wait`, :meth:`ReferenceInput.wait_timed_out`).

The node owns one and calls it; the methods that can release a waiting step return True when the
node should step now. It calls no rclpy API: the clocks, the joint states' stamp and the logger
come in from the node.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from sam_admittance.errors import AdmittanceError
from sam_node.ownership import SingleWriter, sequence_number
from sam_node.wire import RawInput

from sam_admittance import stamps as admittance_stamps
from sam_description import RiggingError
from sam_msgs.msg import PlatformReference

from .errors import NonFiniteInputError
from .latency import ReferencePredictor
from .reference_check import ReferenceCheck


class ReferenceInput:
    """The last good platform reference, its checks, its prediction and the sim-time wait (module doc)."""

    #: sim time: longest wall-time wait of a joint state for the answer to the last force [s]
    REFERENCE_WAIT_S = 1.0

    def __init__(self, check: ReferenceCheck, predictor: ReferencePredictor, nominal_position: Any, *,
                 history: int, sim: bool, on_js_trigger: bool, start_wait_s: float, timeout_s: float,
                 compensate: bool, throttle_s: float, now: Callable[[], float], clock_ns: Callable[[], int],
                 state_stamp: Callable[[], tuple[int, int] | None], com_task_enabled: Callable[[], bool],
                 reject: Callable[[str, Exception | str], None], publisher_count: Callable[[], int],
                 logger: Any) -> None:
        """``now``: the clock of the input timeouts [s]; ``clock_ns``: the node's clock [ns];
        ``state_stamp``: the (sec, nanosec) of the last joint state (None before the first);
        ``com_task_enabled``: whether the platform moves (else nothing to predict); ``reject``:
        the node's count of rejected inputs; ``publisher_count``: the publishers of the topic."""
        self.check = check
        self.predictor = predictor
        #: one writer on platform/reference (sam_node.ownership); its clock is the inputs' timeouts'
        self.writer = SingleWriter('platform/reference', now=now)
        self.raw = RawInput(PlatformReference, 'position', 'velocity', 'acceleration')
        self._sim, self._on_js_trigger = sim, on_js_trigger
        self._now, self._clock_ns, self._state_stamp = now, clock_ns, state_stamp
        self._com_task_enabled, self._reject, self._publisher_count = com_task_enabled, reject, publisher_count
        self._log = logger
        self.timeout = timeout_s  #: older than this [s] -> the last position at rest
        self.compensate = compensate  #: latency compensation on
        self.throttle = throttle_s  #: minimum period of repeated warnings [s]
        #: the last good reference (frame ``hook``) and when it came (``now``)
        self.x = np.array(nominal_position, dtype=float)
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.received_at = -math.inf
        #: (stamp [ns], the node's clock [ns] when sent) of the last forces: the reference age
        self._sent_at: deque[tuple[int, int]] = deque(maxlen=history + 1)
        self.last_force_ns: int | None = None  # stamp of the last platform force sent
        self._ref_stamp_ns = -1  # stamp of the last platform reference received (the start one aside)
        self._have_start = False  # sim time: sam-admittance's start reference has come
        self._pending = False  # sim time: a joint state waits for the answer to the last force
        self._pending_since = 0.0
        self.waits = 0  # ... how many states waited, and how many gave up
        self.wait_timeouts = 0
        self._start_wait = start_wait_s
        self._join = sim  # off after a wait timed out, until a reference comes again
        self.ages: list[float] = []  # [s] of the references in the diagnostics window
        self._replayed: list[int] = []
        self._unmatched = 0
        self._replay_failed = 0

    @property
    def received(self) -> bool:
        """Whether a reference has been applied yet."""
        return math.isfinite(self.received_at)

    def state(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The platform state the step acts on at ``now``: x_p, xd_p, xdd_p."""
        x_p, v_p, a_p = self.x, self.v, self.a
        pred = self.predictor.prediction
        if self.compensate and self._com_task_enabled() and pred is not None and pred.matched:
            # the reference the admittance will publish for the forces in flight (module doc of
            # sam_wbc.latency): the state this step's tau_p acts on, as in one process
            x_p, v_p = pred.position, pred.velocity
        if now - self.received_at > self.timeout:
            v_p, a_p = np.zeros(3), np.zeros(3)
            self._log.warning(
                'no fresh platform reference on platform/reference: using the last position at rest',
                throttle_duration_sec=max(self.throttle, 5.0))
        return x_p, v_p, a_p

    def sent(self, stamp_ns: int, tau_p: np.ndarray) -> None:
        """A platform force was sent, stamped ``stamp_ns``."""
        self.last_force_ns = stamp_ns
        self._sent_at.append((stamp_ns, self._clock_ns()))
        # every force sent is one step of sam-admittance: the replay needs all of them
        try:
            self.predictor.sent(stamp_ns, tau_p)
        except (AdmittanceError, RiggingError) as exc:
            self._replay_failed += 1
            self.predictor.clear()
            self._log.error(f'admittance prediction failed: {exc}: using the reference as is',
                            throttle_duration_sec=self.throttle)

    # ------------------------------------------------------------------ sim time: the wait
    def must_wait(self) -> bool:
        """A joint state came (trigger = joint_state): True when its step waits for the reference."""
        if self._join and not self._answered() and (self._start_wait > 0 or self.last_force_ns is not None):
            # Sim time: sam-admittance answers every force at once (integrated or held); the
            # step waits for that answer, so that it acts on the same reference in every run
            # (the graph is in lockstep: the plant waits for this step meanwhile).
            if not self._pending:
                self._pending, self._pending_since = True, time.monotonic()
                self.waits += 1
            return True
        return False

    def _answered(self) -> bool:
        """Sim time: has the reference answering the last force sent arrived (or is none coming)?"""
        if self.last_force_ns is None:
            # the first step: sam-admittance's start reference (its discovery may come after the
            # first state's; without an admittance the wait gives up after REFERENCE_WAIT_S)
            return self._have_start or self._ref_stamp_ns >= 0
        return self._ref_stamp_ns >= self.last_force_ns

    def wait_timed_out(self) -> bool:
        """The wall-clock check of a waiting step: True when it gave up and the node steps without it."""
        limit = self.REFERENCE_WAIT_S if self.last_force_ns is not None else self._start_wait
        if self._pending and time.monotonic() - self._pending_since > limit:
            self.wait_timeouts += 1
            self._join = False  # until a reference comes again
            what = ('no start reference on platform/reference' if self.last_force_ns is None else
                    f'no platform/reference answering the force of {self.last_force_ns * 1e-9:.3f} s')
            self._log.error(f'{what} within {limit:g} s (wall time): stepping on without it (is '
                            'sam-admittance running?)', throttle_duration_sec=self.throttle)
            self._pending = False
            return True
        return False

    # ------------------------------------------------------------------ references
    def on_raw(self, raw: bytes, info: Any) -> bool:
        """A serialized reference and its message info; True when a waiting step may go now."""
        if not self._writer_ok(info):
            return False
        ref = self.raw
        v = ref.unpack(raw)
        if v is None:  # the first reference, or another layout (frame_id): rclpy
            msg = ref.deserialize(raw)
            ref.learn(raw, msg)
            return self.on_message(msg)
        x, _, a = ref.spans  # position, velocity, acceleration: contiguous
        sec, nanosec = ref.stamp(v)
        return self.use(np.array(v[x.start:a.stop], dtype=float), sec * 1_000_000_000 + nanosec)

    def _writer_ok(self, info: Any) -> bool:
        """The writer check of platform/reference (sam_node.ownership): False while two writers send."""
        w = self.writer
        seen = w.writers_seen
        ok = w.accept(sequence_number(info))
        if not ok:
            self._log.error(f'{w.describe(self._publisher_count())}: reference refused, '
                            'holding the last good one', throttle_duration_sec=self.throttle)
        elif w.writers_seen > seen > 0:
            self._log.warning('platform/reference: a new writer (sam-admittance restarted?); '
                              'a second one sending would be refused')
        return ok

    def _stamp_clocks(self, stamp_ns: int) -> tuple[int, ...]:
        """The clocks [ns] a reference's stamp may be on: the joint states' stamps (the forces carry
        them, and the references the forces'), the node's clock. Sim time: the state's stamp only
        (the step's time, whatever the scheduling), the node's clock before the first state;
        sam-admittance's start reference is exempt (sam_admittance.stamps)."""
        stamp = self._state_stamp()
        js = stamp[0] * 1_000_000_000 + stamp[1] if stamp is not None else None
        if self._sim:
            if stamp_ns == admittance_stamps.START_NS:
                return ()
            if js is not None:
                return (js,)
            now = self._clock_ns()
            return (now,) if now > 0 else ()
        now = self._clock_ns()
        return (now, js) if self._on_js_trigger and js is not None else (now,)

    def on_message(self, msg: PlatformReference) -> bool:
        """A deserialized reference; True when a waiting step may go now."""
        p, v, a = msg.position, msg.velocity, msg.acceleration
        return self.use(np.array([p.x, p.y, p.z, v.x, v.y, v.z, a.x, a.y, a.z]),
                        msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def use(self, stacked: np.ndarray, stamp_ns: int) -> bool:
        """A platform reference: ``stacked`` = [x, v, a] (9,), stamped ``stamp_ns``; True when it is
        the answer a waiting joint state needs (sim time): the node steps now."""
        if not np.all(np.isfinite(stacked)):
            self._reject('platform reference', NonFiniteInputError('platform reference [x, v, a]', stacked))
            return False
        x, v, a = stacked[:3].copy(), stacked[3:6].copy(), stacked[6:].copy()
        verdict = self.check.check(x, v, a, stamp_ns, self._stamp_clocks(stamp_ns),
                                   None if self._sim else time.monotonic())
        if not verdict.ok:
            self._reject(f'platform reference ({verdict.reason})', verdict.detail)
            return False
        self.x, self.v, self.a, self.received_at = x, v, a, self._now()
        if stamp_ns == admittance_stamps.START_NS:
            self._have_start = True
        else:
            self._ref_stamp_ns = max(self._ref_stamp_ns, stamp_ns)
        self._predict(stamp_ns, x, v)
        if self._sim:
            self._join = True
            if self._pending and self._answered():  # the answer a waiting joint state needs
                self._pending = False
                return True
        return False

    def _predict(self, stamp_ns: int, x: np.ndarray, v: np.ndarray) -> None:
        """Latency compensation: the reference replayed over the forces sent after its stamp."""
        age = self._age(stamp_ns)
        if age is not None:
            self.ages.append(age)
        if not self.compensate or not self._com_task_enabled():
            return  # platform locked (winches off): the reference is at rest, nothing to predict
        try:
            pred = self.predictor.reference(stamp_ns, x, v)
        except (AdmittanceError, RiggingError) as exc:
            self._replay_failed += 1
            self.predictor.clear()
            self._log.error(f'admittance replay failed: {exc}: using the reference as is',
                            throttle_duration_sec=self.throttle)
            return
        self._replayed.append(pred.replayed)
        if not pred.matched:
            self._unmatched += 1
            newest = self.predictor.newest_stamp()
            if newest is not None and stamp_ns < newest:
                oldest = self.predictor.oldest_stamp()
                why = ('older than the replay history' if oldest is not None and stamp_ns < oldest
                       else 'not the stamp of a force sent (admittance holding or restarted, or messages lost)')
                self._log.warning(f'platform reference {why}: used as is, without latency compensation',
                                  throttle_duration_sec=max(self.throttle, 5.0))

    def _age(self, stamp_ns: int) -> float | None:
        """The age [s] of a reference on the node's clock: since the force it answers was sent (its
        stamp, or a held one's, sam_admittance.stamps), else since its stamp if that is on the node's
        clock (a held reference on the wall clock); None when neither is known."""
        now = self._clock_ns()
        for stamp, sent in reversed(self._sent_at):
            if stamp == stamp_ns or (self._sim and stamp + 1 == stamp_ns):
                return (now - sent) * 1e-9
            if stamp < stamp_ns - 1:
                break
        if abs(now - stamp_ns) * 1e-9 <= max(self.check.limits.stamp_tolerance_s, 1.0):
            return (now - stamp_ns) * 1e-9
        return None

    # ------------------------------------------------------------------ diagnostics
    def replay_values(self) -> dict[str, Any]:
        """The diagnostics of the latency compensation since the last call (its window ends here)."""
        ages, replays = self.ages, self._replayed
        self.ages, self._replayed = [], []
        values: dict[str, Any] = {'latency_compensation': self.compensate}
        if ages:
            values['reference age last [ms]'] = f'{ages[-1] * 1e3:.2f}'
            values['reference age max [ms]'] = f'{max(ages) * 1e3:.2f}'
        if replays:
            values['replay length last [steps]'] = replays[-1]
            values['replay length max [steps]'] = max(replays)
        values['references used as is'] = self._unmatched
        values['replay failures'] = self._replay_failed
        return values
