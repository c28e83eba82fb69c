"""Which received platform forces become admittance steps: the rate guard and the force bound.

Each force on ``wbc/platform_force`` is one admittance step of ``dt = 1 / rate_hz`` (docs/design.md
§7, §8), so the platform reference advances by one step per force. A sender faster than the
node's clock (a burst, a replay at a higher rate, a controller configured at another rate) would
otherwise move the platform faster than the admittance allows. Two checks bound the steps, and a
third bounds each force.

**The stamps' schedule** (:class:`Schedule`, the sender's clock). A force is a step only if its
stamp is later than the last step's and no earlier than the schedule minus the tolerance (a
fraction of the period, ``stamp_tolerance``), where the schedule is one period after the later
of the last step's stamp and the schedule (the generic cell-rate algorithm). Over a span of
stamps the steps are then at most ``1 + span / dt + stamp_tolerance``, however densely the
forces come: forces stamped within ``1 - stamp_tolerance`` periods are one step. The tolerance is the sender's stamp jitter: none with sam-wbc's ``trigger:=joint_state``
(the stamps are the simulator's or the arm's states, whole periods apart, on simulation time and
on real time), the timer's lateness with ``trigger:=timer`` (a tick more than the tolerance
later than the one after it loses that step). The period is ``floor(1e9 / rate_hz)`` ns, never
longer than the sender's (the simulator rounds its step to whole ns), so a stream of one force
per period is always on the schedule. An unstamped force (stamp 0: tools, tests) is scheduled on
its arrival time on the node's clock instead (a schedule of its own); a stamp older than the
last step's (a restarted sender's clock) starts a new schedule, counted.

**The node's clock** (a token bucket). Steps earn one credit per period of the node's clock
(the monotonic clock; on simulation time ``/clock``, so that a run does not depend on the wall
clock), and hold at most ``1 + catch_up / dt``. A step spends one. This bounds what the stamps
cannot: fabricated stamps, unstamped forces, a clock restarted again and again. A stall of the
node up to ``catch_up`` is caught up in full: the forces queued meanwhile (stamped whole periods
apart) arrive at once and each is a step, as sam-wbc's replay expects. The credits grow
:data:`CLOCK_RATE_MARGIN` faster than the period, so a sender whose clock runs a little faster
than this node's (two crystals) never runs out.

A force that is not a step is **dropped**, counted and published nothing for. It is not kept
as the next step's force: the next step comes with the next force on the schedule, which is newer,
and a reference stamped with one force must be the step of that force (sam-wbc's replay matches
it to the forces it sent; a dropped force shows there as one reference that differs from the
prediction, from which it replays on). In the normal graph no force is dropped, so its steps are
exactly those without the guard.

**The force bound** (:func:`force_plausible`). The admittance's virtual mass turns a force into
an acceleration (``F / M_adm``), which the reference and sam-wbc's coupling compensation carry
at once, before any speed limit acts. A force beyond what the system can exert is not a control
output. The default bound is the weight of everything on the cables (sam.yaml's
``system_mass * gravity``, about 400 N): the cables push the platform sideways by a fraction of
that weight, and sam-wbc's platform force is about 150 N per metre of EE error (a 2.6 m error
to reach it, more than the arm's reach and the platform box together).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sam_description import SamConfig, load_config

#: the node's clock credits steps this much faster than one per period (clock drift between hosts)
CLOCK_RATE_MARGIN = 1e-3


def default_max_force(cfg: SamConfig | None = None) -> float:
    """The default force bound [N]: the weight hanging on the cables (module doc)."""
    c = cfg if cfg is not None else load_config()
    return float(c.system_mass * c.gravity)


def force_plausible(fx: float, fy: float, fz: float, max_force: float) -> bool:
    """Whether the force's magnitude is within ``max_force`` [N] (the caller checked finiteness)."""
    return fx * fx + fy * fy + fz * fz <= max_force * max_force


class Schedule:
    """One step per period on a stream of stamps [ns], early by at most ``tolerance_ns`` (module doc)."""

    def __init__(self, period_ns: int, tolerance_ns: int) -> None:
        self.period_ns, self.tolerance_ns = period_ns, tolerance_ns
        self.last_ns: int | None = None  #: the stamp of the last step
        self.due_ns = 0  #: the stamp the next step is due at
        self.restarts = 0  #: schedules restarted by a stamp older than the last step's

    def on_time(self, stamp_ns: int) -> bool:
        """Whether a step stamped ``stamp_ns`` keeps to the schedule (nothing changes)."""
        last = self.last_ns
        return last is None or stamp_ns < last or (stamp_ns > last and stamp_ns >= self.due_ns - self.tolerance_ns)

    def step(self, stamp_ns: int) -> None:
        """Record a step stamped ``stamp_ns`` (one that :meth:`on_time` accepted)."""
        if self.last_ns is None or stamp_ns < self.last_ns:
            if self.last_ns is not None:
                self.restarts += 1  # the sender's clock went back: a new schedule from this stamp
            self.due_ns = stamp_ns
        self.due_ns = max(stamp_ns, self.due_ns) + self.period_ns
        self.last_ns = stamp_ns


@dataclass
class StepRate:
    """Which forces are admittance steps (module doc): stamps on a schedule, credits on a clock.

    Args:
        rate_hz: the admittance rate (one step per period).
        stamp_tolerance: how much earlier than the schedule a stamp may be [periods].
        catch_up_s: the steps beyond one per period of the node's clock that may be integrated at once [s].
    """

    rate_hz: float
    stamp_tolerance: float
    catch_up_s: float
    early: int = 0  #: forces dropped: stamped before the schedule (or not after the last step's)
    over_budget: int = 0  #: forces dropped: beyond the node clock's credits
    _credits: float = field(default=0.0, repr=False)
    _credit_t: float | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f'rate_hz = {self.rate_hz}: expected > 0')
        if not (math.isfinite(self.stamp_tolerance) and self.stamp_tolerance >= 0.0):
            raise ValueError(f'stamp_tolerance = {self.stamp_tolerance}: expected >= 0 periods')
        if not (math.isfinite(self.catch_up_s) and self.catch_up_s >= 0.0):
            raise ValueError(f'catch_up_s = {self.catch_up_s}: expected >= 0')
        self.period_ns = int(1e9 // self.rate_hz)
        tolerance_ns = round(self.stamp_tolerance * self.period_ns)
        #: the forces' stamps, and the arrival times (node clock) of unstamped forces
        self.stamps = Schedule(self.period_ns, tolerance_ns)
        self.arrivals = Schedule(self.period_ns, tolerance_ns)
        #: most credits held: one step now plus catch_up_s of steps
        self.max_credits = 1.0 + self.catch_up_s * self.rate_hz
        self._credits = self.max_credits

    @property
    def dropped(self) -> int:
        """Forces that were not steps."""
        return self.early + self.over_budget

    @property
    def restarts(self) -> int:
        """Schedules restarted by a stamp older than the last step's."""
        return self.stamps.restarts

    def admit(self, stamp_ns: int, t: float) -> bool:
        """Whether the force stamped ``stamp_ns`` (0: unstamped), received at ``t`` on the node's clock [s],
        is a step; counts it if not."""
        schedule, stamp = (self.stamps, stamp_ns) if stamp_ns > 0 else (self.arrivals, round(t * 1e9))
        if not schedule.on_time(stamp):
            self.early += 1
            return False
        credits = self._credits
        if self._credit_t is not None and t > self._credit_t:
            credits = min(self.max_credits,
                          credits + (t - self._credit_t) * self.rate_hz * (1.0 + CLOCK_RATE_MARGIN))
        self._credit_t = t  # a clock that went back (a restarted simulation) earns from its new time
        if credits < 1.0:
            self._credits = credits
            self.over_budget += 1
            return False
        self._credits = credits - 1.0
        schedule.step(stamp)
        return True

    def values(self) -> dict[str, str]:
        """``/diagnostics`` values."""
        return {'forces_early': str(self.early), 'forces_over_rate': str(self.over_budget),
                'force_schedule_restarts': str(self.restarts),
                'step_credits': f'{self._credits:.1f} of {self.max_credits:.1f}'}
