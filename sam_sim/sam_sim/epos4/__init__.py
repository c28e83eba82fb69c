"""Emulated maxon EPOS4 Compact 50/5 CAN drives (CiA 301 / CiA 402 slaves) for tests and the simulator.

Each drive is a :class:`canopen.LocalNode` built from ``epos4_sam.eds`` (the EPOS4 object
dictionary subset SAM uses, :data:`EDS_PATH`) on any python-can bus, plus a motor / gearhead /
spool model. A master talks to it with plain CANopen (NMT, SDO, PDO, SYNC, heartbeat, EMCY)
exactly as it would to the real drive.

API sketch (the contract the winch driver and the simulator build against)::

    import canopen
    from sam_sim.epos4 import EDS_PATH, Epos4Bank, Epos4Drive, Cia402State

    # three drives (cfg.can.node_ids) on one bus; powered up with the motor positions of the
    # initial cable lengths [m]; context-managed (close() leaves the bus and stops threads)
    with Epos4Bank.open(interface='virtual', channel='sam', initial_lengths=[0.83] * 3) as bank:
        ...                                # the master boots them: boot-up frames are on the bus
        bank.advance(0.001)                # simulated time step [s] for every drive
        bank.cable_lengths()               # (3,) [m] via sam_description.Rigging
        bank.positions()                   # (3,) [inc] motor positions (0x6064)
        drive = bank[2]                    # Epos4Drive of node 2 (also bank.drives, in winch order)

    # one drive on an existing canopen.Network
    drive = Epos4Drive(network, node_id=1, initial_position=0)
    drive.power_on()                       # NMT INITIALISING -> boot-up frame 0x701 -> PRE-OPERATIONAL
    drive.advance(dt)                      # motion, CiA 402 reactions, heartbeat, async TPDOs

    drive.position, drive.velocity         # [inc], [inc/s] (model values, float)
    drive.current                          # [A] estimate (acceleration + cable tension)
    drive.state                            # Cia402State, drive.statusword, drive.error_code
    drive.nmt_state                        # 'PRE-OPERATIONAL', 'OPERATIONAL', 'STOPPED', ...
    drive.set_cable_tension(newton)        # load torque for the current estimate

    # fault injection
    drive.leave_bus() / drive.rejoin_bus()           # stop answering anything / come back
    drive.stop_heartbeat() / drive.resume_heartbeat()
    drive.inject_following_error()                   # fault 0x8611 + EMCY
    drive.inject_overcurrent()                       # fault 0x2310 + EMCY
    drive.inject_fault(code, ramp=False)             # any EPOS4 error code (ramp: quick-stop reaction)
    drive.set_jammed(True)                           # the motor cannot move (following error builds up)
    drive.set_limit_sensor_stuck('negative' | 'positive' | 'off' | None)

    # standalone: three drives on a bus, a wall-clock thread calling advance(dt)
    #   python -m sam_sim.epos4 --interface remote --channel ws://127.0.0.1:PORT/
    #   python -m sam_sim.epos4 --interface virtual --channel sam

Time. Motion is advanced only by :meth:`Epos4Drive.advance` (the simulator calls it every
physics step with its own dt; the standalone runner calls it from a thread with wall-clock dt
and, by default, locks CSP motion to the SYNCs: one 0x60C2 period per SYNC, see
``Epos4Bank.start_realtime(sync_locked=True)``).
Bus timers (producer heartbeat 0x1017, consumer heartbeat 0x1016, async TPDO inhibit time) are
serviced inside ``advance`` against a wall clock (``time.monotonic`` by default, injectable),
because the master on the other side of the bus measures them in wall-clock time.

What the master must know (EPOS4 behaviour reproduced here):

- NMT: boot-up ``0x700+id [0x00]``, then PRE-OPERATIONAL; start / stop / pre-op / reset node /
  reset communication. PDOs only in OPERATIONAL; SDO in PRE-OPERATIONAL and OPERATIONAL.
  Reset node restores the stored parameters (0x1010 ``'save'``) or the EDS defaults.
- PDOs: configured by SDO exactly as on the drive (CiA 301 rules: set bit 31 of the COB-ID
  before changing it, sub 0 = 0 before changing a mapping; violations are SDO aborts).
  RPDO transmission type 0..240 = applied at the next SYNC, 254/255 = applied on reception.
  TPDO type 1..240 = sent every n-th SYNC; 254/255 = sent on change (inhibit time 0x180x:3).
  Every default PDO is valid with type 255: invalidate the ones you do not use.
- CSP (0x6060 = 8): the target received by RPDO is taken at each SYNC and interpolated over
  0x60C2; the motor follows with cfg.winch.motor_max_speed / motor_max_acceleration.
  Following error |demand - actual| > 0x6065 -> fault 0x8611.
- Profile position (0x6060 = 1): controlword bit 4 edge = new set-point (bit 5 change
  immediately, bit 6 relative, bit 8 halt), statusword bit 12 = set-point acknowledge, bit 10 =
  target reached; profile 0x6081 [rpm], 0x6083 / 0x6084 [rpm/s]. Homing (0x6060 = 6), method
  0x6098 = 37: bit 4 edge sets 0x6064 to 0x607C (no motion), statusword bit 12 = homing attained.
  0x6502 advertises exactly these three modes; 0x6060 refuses the others.
- Units: 0x6064 / 0x607A / 0x6062 / 0x60F4 [inc], 0x606C [rpm], 0x6085 [rpm/s],
  0x30D1:01 / :02 [mA] (current; the EPOS4 has no 0x6078).
- 0x60FD bit 0 / bit 1: negative / positive limit (the optical cable-range sensors); while one
  is active, motion further into it is blocked and statusword bit 11 (internal limit) is set.
- Faults send an EMCY ``0x80+id [code lo, code hi, error register, 0 x 5]``, set 0x603F,
  0x1001 and the 0x1003 history; fault reset is the 0 -> 1 edge of controlword bit 7 (EMCY code
  0x0000 follows). Heartbeat loss (0x1016) -> 0x8130 with a quick-stop ramp; following error
  0x8611 and overcurrent 0x2310 -> power stage off at once (brake).

Full documentation: ``sam_sim/README_epos4.md``. Costs: :mod:`sam_sim.epos4.bench`.
"""

from __future__ import annotations

from . import od
from .bank import Epos4Bank
from .cia402 import Cia402State, state_from_statusword
from .drive import Epos4Drive
from .errors import Epos4ConfigError, Epos4Error, Epos4InputError
from .motor import MotorModel, MotorParams
from .od import EDS_PATH, ERROR_NAMES, load_object_dictionary

__all__ = [
    'EDS_PATH', 'ERROR_NAMES', 'Cia402State', 'Epos4Bank', 'Epos4ConfigError', 'Epos4Drive', 'Epos4Error',
    'Epos4InputError', 'MotorModel', 'MotorParams', 'load_object_dictionary', 'od', 'state_from_statusword',
]
