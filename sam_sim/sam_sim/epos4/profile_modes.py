"""Profile position mode (0x6060 = 1) and homing mode (0x6060 = 6) of the drive.

Profile position (CiA 402 §12). A rising edge of controlword bit 4 (new set-point) takes 0x607A
(bit 6 set: relative to the preceding set-point) and acknowledges it in statusword bit 12; bit 12
clears when the master clears bit 4 (the set-point handshake). With bit 5 (change set
immediately) the new set-point replaces the running one at once; without it, it waits in a
one-deep buffer until the running one is reached (a further edge while the buffer is full is not
acknowledged). The demand follows a trapezoidal profile with 0x6081 (profile velocity, rpm),
0x6083 / 0x6084 (profile acceleration / deceleration, rpm/s), clipped to the motor's speed and
acceleration limits (the EPOS4's 0x607F / 0x60C5 do that there; they are not in this dictionary);
the motor tracks the demand as in CSP, with the same following-error supervision. Bit 8 (halt)
stops on 0x6084 and keeps the set-point. Statusword bit 10 (target reached): the demand is at
rest on the last set-point, nothing is buffered and the motor is at rest on it (or, halted, at
rest).

Homing (CiA 402 §10), method 0x6098 = 37 only: the actual position is the home position. A rising
edge of controlword bit 4 (homing operation start) sets 0x6064 to the home offset 0x607C at
once (no motion: the shift between the motor model and the reported positions changes; 0x607A
follows, so a master switching to CSP afterwards starts without a jump); statusword bit 12
(homing attained) and bit 10 (target reached) are then set, bit 10 alone means not started.
"""

from __future__ import annotations

import math

from . import od


class ProfileModes:
    """The profile position and homing modes of :class:`~.drive.Epos4Drive` (a base class of it)."""

    def _reset_profile(self) -> None:
        """Profile state back to rest at the motor position (enable, mode change, reset)."""
        pos = self.motor.position
        self._pp_pos = pos  #: PPM demand [inc, motor frame]
        self._pp_vel = 0.0  #: PPM demand velocity [inc/s]
        self._pp_goal: float | None = None  #: running set-point [inc, motor frame]; None = none since enable
        self._pp_buffer: float | None = None  #: the next set-point (without "change set immediately")
        self._pp_last_setpoint = math.floor(pos + 0.5) + self._pos_shift  #: for relative set-points [inc, 0x607A frame]
        self._setpoint_ack = False
        self._homing_attained = False

    def _profile_control(self, old: int, value: int) -> None:
        """Controlword bits 4..6 in OPERATION ENABLED (PPM / HMM); called under the drive's lock."""
        rising = value & od.CW_NEW_SETPOINT and not old & od.CW_NEW_SETPOINT
        if not value & od.CW_NEW_SETPOINT:
            self._setpoint_ack = False
        if not rising:
            return
        if self._mode == od.MODE_HMM:
            self._home()
        else:
            self._new_setpoint(value)

    def _new_setpoint(self, controlword: int) -> None:
        base = self._pp_last_setpoint if controlword & od.CW_RELATIVE else 0
        target = max(-(1 << 31), min(base + self._target, (1 << 31) - 1))
        goal = float(target - self._pos_shift)
        if controlword & od.CW_CHANGE_IMMEDIATELY or self._pp_at_goal():
            self._pp_goal, self._pp_buffer = goal, None
        elif self._pp_buffer is None:
            self._pp_buffer = goal
        else:
            return  # buffer full: not acknowledged
        self._pp_last_setpoint = target
        self._setpoint_ack = True

    def _pp_at_goal(self) -> bool:
        return self._pp_goal is None or (self._pp_pos == self._pp_goal and self._pp_vel == 0.0)

    def _home(self) -> None:
        method = self._stored(od.HOMING_METHOD, 0)
        if method != od.HOMING_ACTUAL_POSITION:  # only 37 is accepted by 0x6098; a reset cannot change that
            return
        m = self.motor
        self._pos_shift = self._stored(od.HOME_OFFSET, 0) - math.floor(m.position + 0.5)
        self._target = math.floor(m.position + 0.5) + self._pos_shift
        self._reset_profile()
        self._homing_attained = True

    def _profile_step(self, dt: float) -> tuple[float, float]:
        """One step of the PPM demand: (demand at the start, at the end of ``dt``) [inc]."""
        start = self._pp_pos
        v = self._pp_vel
        dec = self._pp_deceleration
        goal = self._pp_goal
        if goal is not None and self._pp_pos == goal and v == 0.0 and self._pp_buffer is not None:
            goal = self._pp_goal = self._pp_buffer
            self._pp_buffer = None
        if goal is None or self._controlword & od.CW_HALT:
            v_cmd = 0.0
        else:
            d = goal - start
            mag = abs(d)
            if mag == 0.0:
                v_cmd = 0.0
            else:
                # the discrete braking curve (as MotorModel.track): k steps of dec*dt reach rest
                # in dec*dt^2*k(k+1)/2; the last step lands exactly
                k = math.sqrt(0.25 + 2.0 * mag / (dec * dt * dt)) - 0.5
                v_cmd = math.copysign(min(mag / dt, dec * dt * k, self._pp_velocity), d)
        dv = v_cmd - v
        limit = (self._pp_acceleration if v * dv > 0.0 or v == 0.0 else dec) * dt
        v += min(max(dv, -limit), limit)
        pos = start + v * dt
        if goal is not None and abs(goal - pos) < 1e-6 and abs(v) <= dec * dt:
            pos, v = goal, 0.0
        self._pp_pos, self._pp_vel = pos, v
        return start, pos

    def _profile_status(self) -> int:
        """Statusword bits 10 / 12 in OPERATION ENABLED, PPM or HMM."""
        if self._mode == od.MODE_HMM:
            return od.SW_TARGET_REACHED | (od.SW_HOMING_ATTAINED if self._homing_attained else 0)
        m = self.motor
        sw = od.SW_SETPOINT_ACK if self._setpoint_ack else 0
        if m.velocity == 0.0 and self._pp_vel == 0.0:
            halted = bool(self._controlword & od.CW_HALT)
            on_goal = self._pp_buffer is None and (self._pp_goal is None or self._pp_pos == self._pp_goal) \
                and abs(self._pp_pos - m.position) < 0.5
            if halted or on_goal:
                sw |= od.SW_TARGET_REACHED
        return sw
