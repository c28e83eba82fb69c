"""Latency compensation of the platform reference: replay the admittance over the forces in flight.

The WBC's model uses the admittance reference x_p^des (docs/design.md §7). In one process the WBC at step k
sees the reference produced by its own tau_p of step k-1. Across processes, tau_p travels to
sam-admittance and x_p^des comes back, so the reference that arrives was produced by an older
force: sam-admittance integrates exactly one step per received force and stamps the reference with
that force's stamp. This module keeps the forces the WBC sent (by stamp) and, from a reference
(x, xd) and its stamp, steps the *same* core (:class:`sam_admittance.Admittance`, same config, same
dt) with every force sent after that stamp. The result is, bit for bit, the reference the
admittance will publish once those forces arrive: the one the next force acts on, as in the
single-process loop. No model beyond the admittance's own (limits and clamps included) is used.

The replay itself is only run when needed: the prediction advances by one step per force sent, and
each kept force remembers the state predicted after it. A reference that equals (bit for bit) the
state predicted for its stamp confirms the prediction, which is then already the replay's result;
only a reference that differs (the first one, a reset or hold of sam-admittance) is replayed. So
the cost is one admittance step per control cycle, not one per force in flight.

If the stamp is not among the forces kept (a held reference of sam-admittance, stamped with its
own clock; a restart; lost messages; older than the replay bound) the reference is used as is.
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass

import numpy as np

from sam_admittance import Admittance


@dataclass(frozen=True)
class Prediction:
    """The platform state for the model (frame ``hook``) and how it was obtained."""

    position: np.ndarray  #: predicted x_p^des [m]
    velocity: np.ndarray  #: predicted xd_p^des [m/s]
    replayed: int  #: forces replayed after the reference's stamp (0: as is, or nothing in flight)
    matched: bool  #: the reference's stamp is a force sent and kept (else: used as is)


class ReferencePredictor:
    """History of the sent tau_p and replay of the admittance from a reference.

    Args:
        admittance: a private :class:`Admittance` with the config of sam-admittance (same dt);
            its state is overwritten by every replay.
        max_replay: most forces replayed after a reference (bounds the latency compensated:
            ``max_replay * dt``); older references are used as is.
    """

    def __init__(self, admittance: Admittance, max_replay: int) -> None:
        if max_replay < 1:
            raise ValueError(f'max_replay = {max_replay}: expected >= 1')
        self.core = admittance
        self.max_replay = int(max_replay)
        # (stamp [ns], tau_p [N]); the reference's own force plus max_replay after it
        self._stamps: deque[int] = deque(maxlen=self.max_replay + 1)
        self._forces: deque[np.ndarray] = deque(maxlen=self.max_replay + 1)
        # the state (x, xd) predicted after each kept force (None: not tracking when it was sent)
        self._states: deque[tuple[np.ndarray, np.ndarray] | None] = deque(maxlen=self.max_replay + 1)
        self.replays = 0  #: references that needed a replay (differed from the prediction)
        self._tracking = False  # the prediction follows the sent forces (last reference matched)
        self.prediction: Prediction | None = None

    def clear(self) -> None:
        """Forget the history (e.g. after a restart of the loop)."""
        self._stamps.clear()
        self._forces.clear()
        self._states.clear()
        self._tracking = False
        self.prediction = None

    def sent(self, stamp_ns: int, tau_p: np.ndarray) -> None:
        """Record a force sent with ``stamp_ns``; advance the prediction by its step."""
        tau = np.array(tau_p, dtype=float)
        if self._stamps and stamp_ns <= self._stamps[-1]:
            # a clock jump back: the old stamps can no longer be ordered against the new ones
            self.clear()
        self._stamps.append(int(stamp_ns))
        self._forces.append(tau)
        if self._tracking and self.prediction is not None:
            s = self.core.step(tau)
            self.prediction = Prediction(s.position, s.velocity, self.prediction.replayed + 1, True)
            self._states.append((s.position, s.velocity))
            if self.prediction.replayed > self.max_replay:
                self._tracking = False  # beyond the bound: keep the last value until a reference
        else:
            self._states.append(None)

    def replay(self, x: np.ndarray, v: np.ndarray, forces: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """The admittance's state after stepping ``forces`` from (x [m], xd [m/s])."""
        core = self.core
        core.x = np.array(x, dtype=float)
        core.v = np.array(v, dtype=float)
        for tau in forces:
            core.step(tau)
        return core.x.copy(), core.v.copy()

    def reference(self, stamp_ns: int, x: np.ndarray, v: np.ndarray) -> Prediction:
        """A reference produced by the force stamped ``stamp_ns``: the predicted current one."""
        i = bisect.bisect_left(self._stamps, int(stamp_ns))
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            n = len(self._stamps) - i - 1
            known = self._states[i]
            if (self._tracking and self.prediction is not None and known is not None
                    and np.array_equal(known[0], x) and np.array_equal(known[1], v)):
                # the admittance did what was predicted: the prediction is the replay's result
                self.prediction = Prediction(self.prediction.position, self.prediction.velocity, n, True)
                return self.prediction
            self.replays += 1
            core = self.core
            core.x = np.array(x, dtype=float)
            core.v = np.array(v, dtype=float)
            self._states[i] = (core.x, core.v)
            for j in range(i + 1, len(self._stamps)):
                s = core.step(self._forces[j])
                self._states[j] = (s.position, s.velocity)
            self._tracking = True
            self.prediction = Prediction(core.x.copy(), core.v.copy(), n, True)
        else:
            self._tracking = False
            self.prediction = Prediction(np.array(x, dtype=float), np.array(v, dtype=float), 0, False)
        return self.prediction

    def newest_stamp(self) -> int | None:
        """Stamp [ns] of the last force sent (None: none kept)."""
        return self._stamps[-1] if self._stamps else None

    def oldest_stamp(self) -> int | None:
        """Stamp [ns] of the oldest force kept (None: none kept)."""
        return self._stamps[0] if self._stamps else None
