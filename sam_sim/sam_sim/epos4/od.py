"""Object-dictionary constants of the emulated EPOS4: indices, error codes, bits, NMT, SDO aborts.

Values follow CiA 301 / CiA 402 and maxon's EPOS4 firmware specification (firmware 0x0170).
The object dictionary itself is ``epos4_sam.eds`` (:func:`load_object_dictionary`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

import canopen

EDS_PATH: Final[Path] = Path(__file__).resolve().parent / 'epos4_sam.eds'

# ------------------------------------------------------------------ object indices
DEVICE_TYPE: Final = 0x1000
ERROR_REGISTER: Final = 0x1001
ERROR_HISTORY: Final = 0x1003  #: sub 0 number of errors (write 0 clears), sub 1 = newest
COB_ID_SYNC: Final = 0x1005
STORE_PARAMETERS: Final = 0x1010
RESTORE_DEFAULTS: Final = 0x1011
COB_ID_EMCY: Final = 0x1014
CONSUMER_HEARTBEAT: Final = 0x1016
PRODUCER_HEARTBEAT: Final = 0x1017
IDENTITY: Final = 0x1018
RPDO_COMM: Final = 0x1400  #: + n, n = 0..3
RPDO_MAP: Final = 0x1600
TPDO_COMM: Final = 0x1800
TPDO_MAP: Final = 0x1A00
N_PDO: Final = 4
CURRENT_ACTUAL_VALUES: Final = 0x30D1  #: sub 1 averaged, sub 2 actual [mA]
ERROR_CODE: Final = 0x603F
CONTROLWORD: Final = 0x6040
STATUSWORD: Final = 0x6041
QUICK_STOP_OPTION: Final = 0x605A
MODES_OF_OPERATION: Final = 0x6060
MODES_OF_OPERATION_DISPLAY: Final = 0x6061
POSITION_DEMAND: Final = 0x6062
POSITION_ACTUAL: Final = 0x6064
FOLLOWING_ERROR_WINDOW: Final = 0x6065
VELOCITY_ACTUAL: Final = 0x606C
TARGET_POSITION: Final = 0x607A
HOME_OFFSET: Final = 0x607C  #: homing: 0x6064 after a homing [inc]
PROFILE_VELOCITY: Final = 0x6081  #: profile position mode [rpm]
PROFILE_ACCELERATION: Final = 0x6083  #: profile position mode [rpm/s]
PROFILE_DECELERATION: Final = 0x6084  #: profile position mode, also its halt [rpm/s]
QUICK_STOP_DECELERATION: Final = 0x6085
INTERPOLATION_PERIOD: Final = 0x60C2  #: sub 1 value, sub 2 index: period = value * 10^index s
HOMING_METHOD: Final = 0x6098
FOLLOWING_ERROR_ACTUAL: Final = 0x60F4
DIGITAL_INPUTS: Final = 0x60FD
SUPPORTED_DRIVE_MODES: Final = 0x6502

#: 0x1010:01 / 0x1011:01 signatures ("save" / "load" as little-endian UNSIGNED32).
SAVE_SIGNATURE: Final = 0x65766173
LOAD_SIGNATURE: Final = 0x64616F6C

PDO_INVALID: Final = 1 << 31  #: COB-ID bit 31: PDO not valid
PDO_NO_RTR: Final = 1 << 30  #: COB-ID bit 30: no RTR allowed (accepted, RTR is not emulated)
PDO_EXTENDED: Final = 1 << 29  #: COB-ID bit 29: 29-bit id (not supported by the EPOS4)
EMCY_INVALID: Final = 1 << 31

# ------------------------------------------------------------------ modes of operation
MODE_NONE: Final = 0
MODE_PP: Final = 1  #: profile position mode
MODE_HMM: Final = 6  #: homing mode
MODE_CSP: Final = 8  #: cyclic synchronous position mode
#: Modes the emulator implements, each accepted by 0x6060. 0x6502 advertises exactly these
#: (bit n - 1 for mode n, CiA 402); the real EPOS4 also reports PV (3), CSV (9) and CST (10),
#: which are not emulated and so not advertised.
EMULATED_MODES: Final = frozenset({MODE_NONE, MODE_PP, MODE_HMM, MODE_CSP})
MODE_NAMES: Final[dict[int, str]] = {MODE_NONE: 'no mode', MODE_PP: 'profile position', MODE_HMM: 'homing',
                                     MODE_CSP: 'cyclic synchronous position'}


def supported_drive_modes(modes: frozenset[int] = EMULATED_MODES) -> int:
    """0x6502 of ``modes`` (CiA 402: bit n - 1 set for mode n > 0)."""
    return sum(1 << (m - 1) for m in modes if m > 0)


def modes_of_supported(bits: int) -> frozenset[int]:
    """The modes (1..32) a 0x6502 value advertises."""
    return frozenset(n + 1 for n in range(32) if bits >> n & 1)


#: 0x6098 methods the emulator implements: 37 = the actual position is the home position
#: (CiA 402 "homing on current position"; no motion, 0x6064 := 0x607C). The robot uses 37.
HOMING_ACTUAL_POSITION: Final = 37
HOMING_METHODS: Final = frozenset({HOMING_ACTUAL_POSITION})

#: 0x605A values the EPOS4 supports: 0 disable drive, 1/2 ramp then switch on disabled,
#: 5/6 ramp then stay in quick stop active (1/5 use the slow-down ramp = 0x6085 here).
QUICK_STOP_OPTIONS: Final = frozenset({0, 1, 2, 5, 6})

# ------------------------------------------------------------------ statusword bits (CiA 402)
SW_READY_TO_SWITCH_ON: Final = 1 << 0
SW_SWITCHED_ON: Final = 1 << 1
SW_OPERATION_ENABLED: Final = 1 << 2
SW_FAULT: Final = 1 << 3
SW_VOLTAGE_ENABLED: Final = 1 << 4
SW_QUICK_STOP: Final = 1 << 5  #: active low: 0 = a quick stop is being executed / active
SW_SWITCH_ON_DISABLED: Final = 1 << 6
SW_WARNING: Final = 1 << 7
SW_REMOTE: Final = 1 << 9
SW_TARGET_REACHED: Final = 1 << 10
SW_INTERNAL_LIMIT: Final = 1 << 11
SW_DRIVE_FOLLOWS: Final = 1 << 12  #: CSP: the drive follows the command value
SW_SETPOINT_ACK: Final = 1 << 12  #: PPM: set-point acknowledge
SW_HOMING_ATTAINED: Final = 1 << 12  #: HMM: homing attained
SW_FOLLOWING_ERROR: Final = 1 << 13  #: CSP, PPM: following error (HMM: homing error)
SW_HOMED: Final = 1 << 15  #: EPOS4: position referenced to home position

# ------------------------------------------------------------------ controlword bits
CW_SWITCH_ON: Final = 1 << 0
CW_ENABLE_VOLTAGE: Final = 1 << 1
CW_QUICK_STOP: Final = 1 << 2  #: active low
CW_ENABLE_OPERATION: Final = 1 << 3
CW_NEW_SETPOINT: Final = 1 << 4  #: PPM: new set-point (rising edge); HMM: homing operation start
CW_CHANGE_IMMEDIATELY: Final = 1 << 5  #: PPM: the new set-point replaces the running one at once
CW_RELATIVE: Final = 1 << 6  #: PPM: 0x607A is relative to the preceding set-point
CW_FAULT_RESET: Final = 1 << 7
CW_HALT: Final = 1 << 8  #: PPM: stop on 0x6084 (the set-point is kept)

# ------------------------------------------------------------------ digital inputs 0x60FD
DI_NEGATIVE_LIMIT: Final = 1 << 0
DI_POSITIVE_LIMIT: Final = 1 << 1
DI_HOME: Final = 1 << 2

# ------------------------------------------------------------------ error register 0x1001 bits
ER_GENERIC: Final = 1 << 0
ER_CURRENT: Final = 1 << 1
ER_VOLTAGE: Final = 1 << 2
ER_TEMPERATURE: Final = 1 << 3
ER_COMMUNICATION: Final = 1 << 4
ER_DEVICE_PROFILE: Final = 1 << 5
ER_MANUFACTURER: Final = 1 << 7

# ------------------------------------------------------------------ EPOS4 error codes (0x603F / EMCY)
ERR_NONE: Final = 0x0000
ERR_GENERIC: Final = 0x1000
ERR_OVERCURRENT: Final = 0x2310
ERR_OVERVOLTAGE: Final = 0x3210
ERR_UNDERVOLTAGE: Final = 0x3220
ERR_THERMAL_OVERLOAD: Final = 0x4210
ERR_POSITION_SENSOR: Final = 0x7320
ERR_CAN_PASSIVE: Final = 0x8120
ERR_CAN_HEARTBEAT: Final = 0x8130
ERR_CAN_BUS_OFF: Final = 0x81FD
ERR_RPDO_TIMEOUT: Final = 0x8250
ERR_FOLLOWING_ERROR: Final = 0x8611
ERR_NEGATIVE_LIMIT_SWITCH: Final = 0x8A80
ERR_POSITIVE_LIMIT_SWITCH: Final = 0x8A81
ERR_WATCHDOG: Final = 0xFF02

ERROR_NAMES: Final[dict[int, str]] = {
    ERR_NONE: 'no error',
    ERR_GENERIC: 'generic error',
    ERR_OVERCURRENT: 'overcurrent error',
    ERR_OVERVOLTAGE: 'overvoltage error',
    ERR_UNDERVOLTAGE: 'undervoltage error',
    ERR_THERMAL_OVERLOAD: 'thermal overload error',
    ERR_POSITION_SENSOR: 'position sensor error',
    ERR_CAN_PASSIVE: 'CAN passive mode error',
    ERR_CAN_HEARTBEAT: 'CAN heartbeat error',
    ERR_CAN_BUS_OFF: 'CAN bus off',
    ERR_RPDO_TIMEOUT: 'RPDO timeout',
    ERR_FOLLOWING_ERROR: 'following error',
    ERR_NEGATIVE_LIMIT_SWITCH: 'negative limit switch error',
    ERR_POSITIVE_LIMIT_SWITCH: 'positive limit switch error',
    ERR_WATCHDOG: 'watchdog error',
}


def error_register_for(code: int) -> int:
    """Error register 0x1001 value (CiA 301 bits) while error ``code`` is active."""
    if code == ERR_NONE:
        return 0
    reg = ER_GENERIC
    group = code & 0xF000
    if group == 0x2000:
        reg |= ER_CURRENT
    elif group == 0x3000:
        reg |= ER_VOLTAGE
    elif group == 0x4000:
        reg |= ER_TEMPERATURE
    elif code & 0xFF00 in (0x8100, 0x8200):
        reg |= ER_COMMUNICATION
    elif group == 0x8000:
        reg |= ER_DEVICE_PROFILE
    elif group == 0xF000 or group == 0x7000:
        reg |= ER_MANUFACTURER
    return reg


# ------------------------------------------------------------------ NMT (CiA 301)
NMT_INITIALISING: Final = 0x00
NMT_STOPPED: Final = 0x04
NMT_OPERATIONAL: Final = 0x05
NMT_PRE_OPERATIONAL: Final = 0x7F
NMT_STATE_NAMES: Final[dict[int, str]] = {
    NMT_INITIALISING: 'INITIALISING', NMT_STOPPED: 'STOPPED', NMT_OPERATIONAL: 'OPERATIONAL',
    NMT_PRE_OPERATIONAL: 'PRE-OPERATIONAL',
}
NMT_CS_START: Final = 0x01
NMT_CS_STOP: Final = 0x02
NMT_CS_PRE_OPERATIONAL: Final = 0x80
NMT_CS_RESET_NODE: Final = 0x81
NMT_CS_RESET_COMMUNICATION: Final = 0x82

# ------------------------------------------------------------------ SDO abort codes (CiA 301)
ABORT_UNSUPPORTED_ACCESS: Final = 0x06010000
ABORT_NOT_IN_OD: Final = 0x06020000
ABORT_NOT_MAPPABLE: Final = 0x06040041
ABORT_PDO_LENGTH: Final = 0x06040042
ABORT_LENGTH_MISMATCH: Final = 0x06070010
ABORT_VALUE_RANGE: Final = 0x06090030
ABORT_CANNOT_STORE: Final = 0x08000020
ABORT_DEVICE_STATE: Final = 0x08000022
ABORT_NO_DATA: Final = 0x08000024


def load_object_dictionary(node_id: int) -> canopen.ObjectDictionary:
    """Parse ``epos4_sam.eds`` with ``$NODEID`` resolved for ``node_id`` (1..127)."""
    return canopen.import_od(str(EDS_PATH), node_id)
