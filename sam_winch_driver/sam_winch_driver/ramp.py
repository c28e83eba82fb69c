"""Per-cycle target generation: a velocity- and acceleration-limited tracker (scalar, allocation free).

The drive in CSP follows whatever target arrives at each SYNC, and faults (0x8611) when its
demand runs more than 0x6065 increments ahead of the motor. A step in the commanded length
(a new command after a pause, a clamp, recovery) must therefore become a profile the motor can
follow: |v| <= v_max and |a| <= a_max, arriving on the goal without overshoot. The goal may move
(velocity feed-forward), so the tracker closes on ``(p_goal, v_goal)``.

Runs at the SYNC rate for every drive: plain floats, no numpy.
"""

from __future__ import annotations

import math


def track(p: float, v: float, p_goal: float, v_goal: float, v_max: float, a_max: float,
          dt: float) -> tuple[float, float]:
    """One step of the tracker; returns the next (position, velocity).

    Args:
        p, v: current profile position [inc] and velocity [inc/s].
        p_goal, v_goal: where the goal is at the end of this step [inc] and its velocity [inc/s].
        v_max: speed limit [inc/s] (> 0); a_max: acceleration limit [inc/s^2] (> 0).
        dt: step [s] (the SYNC period).
    """
    adt = a_max * dt
    e = p_goal - p
    v_need = e / dt  # the velocity that lands on the goal at the end of this step
    if abs(v_need - v) <= adt and abs(v_need - v_goal) <= adt and abs(v_need) <= v_max:
        return p_goal, v_goal  # reachable now, and the goal's speed can be matched next step
    # Error relative to the goal's own motion during this step, then the largest closing speed
    # that can still be braked to the goal's speed in that distance (discrete-time braking
    # curve: v_k = a dt k covers a dt^2 k (k + 1) / 2).
    e_rel = e - v_goal * dt
    v_close = math.sqrt(2.0 * a_max * abs(e_rel) + 0.25 * adt * adt) - 0.5 * adt
    v_des = max(-v_max, min(v_max, v_goal + math.copysign(v_close, e_rel)))
    v_new = v + max(-adt, min(adt, v_des - v))
    return p + v_new * dt, v_new


def brake(p: float, v: float, a_max: float, dt: float) -> tuple[float, float]:
    """One step of stopping as fast as ``a_max`` allows (hold: the goal is gone or stale)."""
    adt = a_max * dt
    v_new = 0.0 if abs(v) <= adt else v - math.copysign(adt, v)
    return p + v_new * dt, v_new
