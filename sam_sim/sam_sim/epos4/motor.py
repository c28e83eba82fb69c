"""Motor / gearhead / spool model of one SAM winch (maxon RE50 + GP 52 C 343/8 + 40 mm drum).

Plain floats in motor increments (the EPOS4's position unit, 2000 inc per motor turn) and
seconds. The EPOS4's cascaded position / velocity / current loops are modelled as an ideal
tracker with the drive's limits: each step it commands the velocity that lands on the
reference as fast as the acceleration limit allows without overshoot (the discrete
time-optimal braking curve), then saturates acceleration and speed. A stationary reference
is reached exactly; a ramp is tracked with zero steady-state lag; a reference faster than
the limits builds up a following error, as on the real drive.

The current is estimated from the torque balance on the rotor (rotor inertia times
acceleration, minus the cable tension reflected through spool and gear; gear losses and
friction neglected). Two constants are not in ``sam.yaml`` and live here with their sources:
:data:`RE50_ROTOR_INERTIA` and :data:`CURRENT_AVERAGING_TIME_CONSTANT`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sam_description import SamConfig

#: Rotor inertia of the maxon RE50 200 W (datasheet: 542 g cm^2) [kg m^2]; not in sam.yaml.
RE50_ROTOR_INERTIA = 542e-7

#: Time constant of the EPOS4's "current actual value averaged" (0x30D1:01) filter [s];
#: assumption (maxon does not publish it; a few ms is what EPOS Studio traces show).
CURRENT_AVERAGING_TIME_CONSTANT = 0.005


@dataclass(frozen=True)
class MotorParams:
    """Limits and constants of one winch drive train, in EPOS4 units.

    Attributes:
        increments_per_turn: encoder increments per motor turn [inc/turn].
        max_speed: motor speed limit [inc/s].
        max_acceleration: motor acceleration limit [inc/s^2].
        torque_constant: [N m/A].
        nominal_current, max_current: [A].
        rotor_inertia: motor rotor inertia [kg m^2].
        tension_to_motor_torque: motor torque per newton of cable tension, r_spool / gear [m].
        direction: +1 / -1, the sign of the increments when paying out cable.
    """

    increments_per_turn: int
    max_speed: float
    max_acceleration: float
    torque_constant: float
    nominal_current: float
    max_current: float
    rotor_inertia: float
    tension_to_motor_torque: float
    direction: float

    @classmethod
    def from_config(cls, cfg: SamConfig, winch_index: int) -> MotorParams:
        """Parameters of winch ``winch_index`` (0..2) from the constants file."""
        w = cfg.winch
        inc_per_rad = w.increments_per_turn / (2.0 * math.pi)
        return cls(increments_per_turn=int(w.increments_per_turn),
                   max_speed=w.motor_max_speed * inc_per_rad,
                   max_acceleration=w.motor_max_acceleration * inc_per_rad,
                   torque_constant=w.motor_torque_constant, nominal_current=w.nominal_current,
                   max_current=w.max_current, rotor_inertia=RE50_ROTOR_INERTIA,
                   tension_to_motor_torque=w.spool_radius / w.gear_ratio,
                   direction=float(w.direction[winch_index]))

    @property
    def rad_per_increment(self) -> float:
        return 2.0 * math.pi / self.increments_per_turn

    def rpm(self, inc_per_s: float) -> float:
        """Motor speed [rpm] of a velocity in [inc/s]."""
        return inc_per_s * 60.0 / self.increments_per_turn

    def rpm_per_s_to_inc(self, rpm_per_s: float) -> float:
        """Acceleration [inc/s^2] of a value in [rpm/s] (the unit of 0x6085)."""
        return rpm_per_s * self.increments_per_turn / 60.0


class MotorModel:
    """State of one motor: position [inc], velocity [inc/s], acceleration [inc/s^2], current [A].

    Args:
        params: drive-train constants and limits.
        position: initial motor position [inc].
    """

    def __init__(self, params: MotorParams, position: float = 0.0) -> None:
        self.params = params
        self.position = float(position)
        self.velocity = 0.0
        self.acceleration = 0.0
        self.current = 0.0  #: [A] estimate of the last step
        self.current_averaged = 0.0  #: [A] first-order filtered current
        self.tension = 0.0  #: cable tension acting on the spool [N]

    # ---------------------------------------------------------------- motion primitives
    def track(self, dt: float, ref_start: float, ref_end: float, *, block_negative: bool = False,
              block_positive: bool = False) -> None:
        """Follow a reference moving from ``ref_start`` to ``ref_end`` [inc] during ``dt`` [s].

        ``block_negative`` / ``block_positive`` forbid motion towards negative / positive
        increments (an active limit sensor): the velocity in that direction is cut to zero.
        """
        p = self.params
        v_ref = (ref_end - ref_start) / dt
        # Error left if the reference motion were copied exactly; closed by a relative velocity
        # on the discrete braking curve (k steps of a*dt reach rest in a*dt^2*k(k+1)/2), capped so
        # that the last step lands exactly.
        d = ref_start - self.position
        mag = abs(d)
        u = 0.0
        if mag > 0.0:
            a_dt = p.max_acceleration * dt
            k = math.sqrt(0.25 + 2.0 * mag / (a_dt * dt)) - 0.5
            u = math.copysign(min(mag / dt, a_dt * k), d)
        self._step(dt, v_ref + u, p.max_acceleration, block_negative, block_positive)

    def decelerate(self, dt: float, deceleration: float, *, block_negative: bool = False,
                   block_positive: bool = False) -> None:
        """Ramp the speed to zero with ``deceleration`` [inc/s^2] (quick stop, fault reaction)."""
        v = self.velocity
        dv = min(abs(v), deceleration * dt)
        self._step(dt, v - math.copysign(dv, v), math.inf, block_negative, block_positive)

    def brake(self) -> None:
        """Brake engaged / power stage off: the position is frozen, no current."""
        self.velocity = 0.0
        self.acceleration = 0.0
        self.current = 0.0
        self.current_averaged = 0.0

    def jammed(self, dt: float, pulling_towards: float) -> None:
        """The spool is blocked while the drive pushes towards ``pulling_towards`` [inc]: stall."""
        self.velocity = 0.0
        self.acceleration = 0.0
        d = pulling_towards - self.position
        self.current = math.copysign(self.params.max_current, d) if d else self._holding_current()
        self._average_current(dt)

    @property
    def at_rest(self) -> bool:
        return self.velocity == 0.0

    # ---------------------------------------------------------------- internals
    def _step(self, dt: float, v_cmd: float, max_acc: float, block_negative: bool, block_positive: bool) -> None:
        p = self.params
        v0 = self.velocity
        dv_max = max_acc * dt
        v = v0 + min(max(v_cmd - v0, -dv_max), dv_max)
        v = min(max(v, -p.max_speed), p.max_speed)
        if (block_negative and v < 0.0) or (block_positive and v > 0.0):
            v = 0.0
        self.acceleration = (v - v0) / dt
        self.velocity = v
        self.position += v * dt
        # Current from the torque balance on the rotor: J * alpha = tau_motor + tau_cable, with the
        # cable tension pulling towards paying out (+direction in increments).
        tau_cable = p.direction * self.tension * p.tension_to_motor_torque
        tau_motor = p.rotor_inertia * self.acceleration * p.rad_per_increment - tau_cable
        self.current = min(max(tau_motor / p.torque_constant, -p.max_current), p.max_current)
        self._average_current(dt)

    def _holding_current(self) -> float:
        p = self.params
        return -p.direction * self.tension * p.tension_to_motor_torque / p.torque_constant

    def _average_current(self, dt: float) -> None:
        alpha = min(1.0, dt / CURRENT_AVERAGING_TIME_CONSTANT)
        self.current_averaged += alpha * (self.current - self.current_averaged)
