"""The EPOS4 object-dictionary subset the master uses (CiA 301 / CiA 402, EPOS4 firmware 0x0170).

The master needs the index, sub-index and data type of every object it reads, writes or maps
into a PDO; it does not need the drive's full EDS. :func:`master_object_dictionary` builds that
subset in code so the driver runs against any EPOS4 without shipping maxon's EDS; pass an EDS
file to :class:`~sam_winch_driver.config.DriverConfig` instead to use the vendor's file.
"""

from __future__ import annotations

from canopen import objectdictionary as od
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable

# CiA 301 communication objects
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
ERROR_HISTORY = 0x1003  #: pre-defined error field: sub 0 = count, sub 1 = the newest error
COB_ID_SYNC = 0x1005
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017
RPDO_COMM = 0x1400  #: + n - 1 for RPDO n
RPDO_MAP = 0x1600
TPDO_COMM = 0x1800
TPDO_MAP = 0x1A00

# CiA 402 drive objects
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
VELOCITY_ACTUAL = 0x606C
TARGET_POSITION = 0x607A
INTERPOLATION_PERIOD = 0x60C2
DIGITAL_INPUTS = 0x60FD

# maxon-specific objects
CURRENT_ACTUAL_VALUES = 0x30D1  #: sub 1 averaged, sub 2 actual [mA] (INT32); the EPOS4 has no 0x6078
CURRENT_ACTUAL_SUB = 2
CURRENT_UNIT_A = 1e-3  #: 0x30D1 unit [A]

#: CiA 402 "servo drive" device profile number in the low 16 bits of 0x1000.
PROFILE_402 = 0x0192
#: 0x6060 value for cyclic synchronous position mode.
MODE_CSP = 8
#: 0x605A: slow down on the quick-stop ramp and stay in QUICK STOP ACTIVE (EPOS4 default).
QUICK_STOP_STAY = 6
#: 0x60FD bits (CiA 402): the optical cable-range sensors are wired as limit switches.
DI_NEGATIVE_LIMIT = 1 << 0
DI_POSITIVE_LIMIT = 1 << 1
DI_HOME = 1 << 2
#: PDO communication parameter sub-index 1 bit 31: PDO not valid.
PDO_NOT_VALID = 0x80000000

NUM_PDOS = 4  #: EPOS4 has 4 RPDOs and 4 TPDOs


def _var(name: str, index: int, subindex: int, data_type: int, access: str = 'rw', *,
         mappable: bool = False, default: int | None = None) -> ODVariable:
    v = ODVariable(name, index, subindex)
    v.data_type = data_type
    v.access_type = access
    v.pdo_mappable = mappable
    v.default = default
    return v


def _add(d: ObjectDictionary, name: str, index: int, data_type: int, access: str = 'rw', **kw: object) -> None:
    d.add_object(_var(name, index, 0, data_type, access, **kw))  # type: ignore[arg-type]


def _pdo_comm(index: int, name: str, cob_id: int, tpdo: bool) -> ODRecord:
    r = ODRecord(name, index)
    r.add_member(_var('Highest sub-index supported', index, 0, od.UNSIGNED8, 'const', default=3 if tpdo else 2))
    r.add_member(_var('COB-ID', index, 1, od.UNSIGNED32, default=cob_id))
    r.add_member(_var('Transmission type', index, 2, od.UNSIGNED8, default=255))
    if tpdo:  # the EPOS4 has no event timer (sub 5)
        r.add_member(_var('Inhibit time', index, 3, od.UNSIGNED16, default=0))
    return r


def _pdo_map(index: int, name: str) -> ODRecord:
    r = ODRecord(name, index)
    r.add_member(_var('Number of mapped objects', index, 0, od.UNSIGNED8, default=0))
    for sub in range(1, 9):
        r.add_member(_var(f'Mapped object {sub}', index, sub, od.UNSIGNED32, default=0))
    return r


def master_object_dictionary(node_id: int) -> ObjectDictionary:
    """The objects the master accesses on one EPOS4 (types as in maxon's EDS)."""
    d = ObjectDictionary()
    d.node_id = node_id
    _add(d, 'Device type', DEVICE_TYPE, od.UNSIGNED32, 'ro')
    _add(d, 'Error register', ERROR_REGISTER, od.UNSIGNED8, 'ro', mappable=True)
    hist = ODArray('Pre-defined error field', ERROR_HISTORY)
    hist.add_member(_var('Number of errors', ERROR_HISTORY, 0, od.UNSIGNED8, default=0))
    hist.add_member(_var('Standard error field 1', ERROR_HISTORY, 1, od.UNSIGNED32, 'ro', default=0))
    d.add_object(hist)
    _add(d, 'COB-ID SYNC', COB_ID_SYNC, od.UNSIGNED32)
    hb = ODArray('Consumer heartbeat time', CONSUMER_HEARTBEAT)
    hb.add_member(_var('Highest sub-index supported', CONSUMER_HEARTBEAT, 0, od.UNSIGNED8, 'ro', default=1))
    hb.add_member(_var('Consumer heartbeat time 1', CONSUMER_HEARTBEAT, 1, od.UNSIGNED32))
    d.add_object(hb)
    _add(d, 'Producer heartbeat time', PRODUCER_HEARTBEAT, od.UNSIGNED16)
    for n in range(NUM_PDOS):
        d.add_object(_pdo_comm(RPDO_COMM + n, f'Receive PDO {n + 1} parameter', 0x200 + 0x100 * n + node_id, False))
        d.add_object(_pdo_map(RPDO_MAP + n, f'Receive PDO {n + 1} mapping'))
        d.add_object(_pdo_comm(TPDO_COMM + n, f'Transmit PDO {n + 1} parameter', 0x180 + 0x100 * n + node_id, True))
        d.add_object(_pdo_map(TPDO_MAP + n, f'Transmit PDO {n + 1} mapping'))
    _add(d, 'Error code', ERROR_CODE, od.UNSIGNED16, 'ro', mappable=True)
    _add(d, 'Controlword', CONTROLWORD, od.UNSIGNED16, mappable=True)
    _add(d, 'Statusword', STATUSWORD, od.UNSIGNED16, 'ro', mappable=True)
    _add(d, 'Quick stop option code', QUICK_STOP_OPTION, od.INTEGER16)
    _add(d, 'Modes of operation', MODES_OF_OPERATION, od.INTEGER8, mappable=True)
    _add(d, 'Modes of operation display', MODES_OF_OPERATION_DISPLAY, od.INTEGER8, 'ro', mappable=True)
    _add(d, 'Position actual value', POSITION_ACTUAL, od.INTEGER32, 'ro', mappable=True)
    _add(d, 'Following error window', FOLLOWING_ERROR_WINDOW, od.UNSIGNED32)
    _add(d, 'Velocity actual value', VELOCITY_ACTUAL, od.INTEGER32, 'ro', mappable=True)
    cur = ODRecord('Current actual values', CURRENT_ACTUAL_VALUES)
    cur.add_member(_var('Highest sub-index supported', CURRENT_ACTUAL_VALUES, 0, od.UNSIGNED8, 'const', default=2))
    cur.add_member(_var('Current actual value averaged', CURRENT_ACTUAL_VALUES, 1, od.INTEGER32, 'ro', mappable=True))
    cur.add_member(_var('Current actual value', CURRENT_ACTUAL_VALUES, 2, od.INTEGER32, 'ro', mappable=True))
    d.add_object(cur)
    _add(d, 'Target position', TARGET_POSITION, od.INTEGER32, mappable=True)
    ip = ODRecord('Interpolation time period', INTERPOLATION_PERIOD)
    ip.add_member(_var('Highest sub-index supported', INTERPOLATION_PERIOD, 0, od.UNSIGNED8, 'const', default=2))
    ip.add_member(_var('Interpolation time period value', INTERPOLATION_PERIOD, 1, od.UNSIGNED8, default=1))
    ip.add_member(_var('Interpolation time index', INTERPOLATION_PERIOD, 2, od.INTEGER8, default=-3))
    d.add_object(ip)
    _add(d, 'Digital inputs', DIGITAL_INPUTS, od.UNSIGNED32, 'ro', mappable=True)
    return d


def interpolation_period(period_s: float) -> tuple[int, int]:
    """0x60C2 encoding of a SYNC period: (value 1..255, index) with value * 10**index == period [s].

    Raises:
        ValueError: the period has no exact encoding with a 1..255 mantissa (e.g. 1/3 ms).
    """
    # Milliseconds first: the EPOS4 only accepts index -3 (0x60C2:02 is fixed there).
    for index in (-3, -4, -5, -6, -2, -1, 0):
        value = period_s / 10.0 ** index
        r = round(value)
        if 1 <= r <= 255 and abs(value - r) < 1e-6 * max(1.0, r):
            return r, index
    msg = f'{period_s} s has no 0x60C2 encoding value * 10**index with an integer value in 1..255'
    raise ValueError(msg)
