"""What the driver knows and reports: the driver :class:`Mode`, the master-side :class:`Drive` image,
the status snapshots and the command types."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import canopen
import numpy as np

from . import objects as obj
from .cia402 import DriveState
from .emcy import Emergency
from .nmt import HeartbeatMonitor


class Mode(Enum):
    """What the master asks of the drives."""

    OFF = 'off'  #: not started (or stopped)
    DISABLED = 'disabled'  #: power stages off (READY TO SWITCH ON), brakes on
    ENABLING = 'enabling'  #: stepping every drive to OPERATION ENABLED, targets = actual
    ENABLED = 'enabled'  #: following commands
    HALTED = 'halted'  #: quick stop on request (~/halt)
    FAULTED = 'faulted'  #: a drive faulted or was lost; the others quick-stopped (latched)
    RECOVERING = 'recovering'  #: fault reset + re-enable in progress


@dataclass
class Drive:
    """Master-side image of one drive; written by the receiving thread (TPDO, heartbeat, EMCY)."""

    node_id: int
    name: str
    node: canopen.RemoteNode
    heartbeat: HeartbeatMonitor
    statusword: int = 0
    state: DriveState = DriveState.UNKNOWN
    position: int = 0  #: 0x6064 [inc]
    current_raw: int = 0  #: 0x30D1:02 [mA]
    digital_inputs: int = 0  #: 0x60FD
    tpdo1_time: float = -math.inf  #: monotonic reception time of the last TPDO1 [s]
    tpdo1_count: int = 0
    tpdo2_count: int = 0
    target: int = 0  #: last target sent [inc]
    ramp_p: float = 0.0  #: target profile position [inc]
    ramp_v: float = 0.0  #: target profile velocity [inc/s]
    controlword: int = 0  #: last controlword sent
    fault: str = ''  #: latched reason this drive stopped the system, '' = none
    #: the latched fault is a communication one (heartbeat, TPDO1 silence, 0x8130, the bus down):
    #: the kind the driver may recover from by itself (``DriverConfig.auto_recover_max``)
    fault_comm: bool = False
    #: in FAULT with 0x8130 (CAN heartbeat) since before this master started: the previous master
    #: stopped sending heartbeats (killed, crashed). Not a fault of this master; the enable
    #: sequence resets it
    inherited_fault: bool = False
    error_code: int = 0  #: last EMCY code (0 = none since the last recovery)
    emcy_log: list[Emergency] = field(default_factory=list)
    _reset_edge: int = 0  #: fault reset: cycles spent in the bit-7-low phase
    # Velocity estimate: positions sampled every cycle over a short window.
    _vel_pos: list[int] = field(default_factory=lambda: [0] * 16)
    _vel_t: list[float] = field(default_factory=lambda: [0.0] * 16)

    @property
    def limit_negative(self) -> bool:
        return bool(self.digital_inputs & obj.DI_NEGATIVE_LIMIT)

    @property
    def limit_positive(self) -> bool:
        return bool(self.digital_inputs & obj.DI_POSITIVE_LIMIT)


@dataclass(frozen=True)
class DriveStatus:
    """Snapshot of one drive (fields as ``sam_msgs/DriveStatus``)."""

    node_id: int
    name: str
    nmt_state: str
    state: DriveState
    statusword: int
    error_code: int
    error_name: str
    position_actual: int  #: [inc]
    position_target: int  #: [inc]
    current: float  #: motor current [A]
    limit_negative: bool
    limit_positive: bool
    heartbeat_age: float  #: [s], inf = never heard
    fault: str  #: why this drive stopped the system, '' = not at fault


@dataclass(frozen=True)
class DriverStatus:
    """Snapshot of the driver (fields as ``sam_msgs/WinchStatus`` plus joint states)."""

    mode: Mode
    drives: tuple[DriveStatus, ...]
    enabled: bool  #: every drive in OPERATION ENABLED and following commands
    holding: bool  #: holding position (command timeout, fault, halt, disabled)
    bus_load: float  #: computed bus load of the configuration [0..1]
    message: str  #: why not enabled / why holding; '' when all is well
    lengths: np.ndarray  #: (n,) measured cable lengths [m]
    rates: np.ndarray  #: (n,) cable rates [m/s]
    currents: np.ndarray  #: (n,) motor currents [A]
    command_clamped: np.ndarray  #: (n,) bool: the last command was clamped into range
    cycles: int  #: SYNC cycles sent
    late_cycles: int  #: cycles that started more than LATE_FRACTION of a period late


@dataclass(frozen=True)
class CommandResult:
    """Outcome of :meth:`WinchDriver.command`."""

    lengths: np.ndarray  #: (n,) lengths actually commanded (clamped) [m]
    clamped: np.ndarray  #: (n,) bool
    message: str  #: '' or what was clamped


@dataclass(frozen=True)
class _Command:
    increments: tuple[int, ...]
    inc_rates: tuple[float, ...]
    stamp: float  #: reception time on the driver's clock [s]; on simulated time the message's stamp
