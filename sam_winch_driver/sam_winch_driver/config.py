"""The master's settings: :class:`DriverConfig`, its validation, and the bus load it produces."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from sam_description.config import SamConfig, load_config

from . import objects as obj
from . import pdo
from .busload import BusLoad, cyclic_bus_load
from .errors import ConfigurationError

#: Longest ``sync_spin_s`` as a fraction of the SYNC period (the spin holds the interpreter lock).
MAX_SPIN_FRACTION = 0.25


@dataclass(frozen=True)
class DriverConfig:
    """Settings of the master (SI units). ``validate()`` names the offending field and valid range."""

    node_ids: tuple[int, ...] = (1, 2, 3)  #: CANopen node ids, cable i = node_ids[i]
    names: tuple[str, ...] = ('winch_1', 'winch_2', 'winch_3')
    bitrate: int = 1_000_000  #: CAN bit rate [bit/s] (for the bus-load budget; the bus is opened outside)
    sync_period_s: float = 0.001  #: SYNC / control period [s]
    heartbeat_period_s: float = 0.1  #: producer heartbeat of the drives (0x1017) and of the master [s]
    heartbeat_timeout_s: float = 0.35  #: consumer timeout, master side and drive side (0x1016) [s]
    command_timeout_s: float = 0.1  #: no command for this long -> hold position [s]
    max_bus_load: float = 0.8  #: refuse to start above this computed bus load [0..1]
    tpdo2_divider: int = 10  #: TPDO2 (current, digital inputs) every n-th SYNC
    master_node_id: int = 0x7F  #: id of the master's own heartbeat (the drives consume it)
    following_error_window: int = 2000  #: 0x6065 [inc]
    max_rate: float = 0.25  #: cable rate limit of the target profile [m/s]
    max_accel: float = 0.75  #: cable acceleration limit of the target profile [m/s^2]
    limit_sensor_margin: float = 0.005  #: the optical sensors trip this far from the range ends [m]
    eds_path: str = ''  #: vendor EDS for the drives; '' = the built-in object subset
    realtime_priority: int = 0  #: SCHED_FIFO priority of the SYNC thread (1..99), 0 = normal scheduling
    #: Busy-wait this long before each SYNC instead of sleeping [s]: the thread sleeps to
    #: ``slot - sync_spin_s``, takes in the received frames, then spins on the clock to the slot.
    #: 0 = sleep to the slot. The spin is CPU the driver spends every cycle (counted in its CPU
    #: figures); below ``MAX_SPIN_FRACTION`` of a period.
    sync_spin_s: float = 0.0
    #: Automatic re-enables after a communication fault (heartbeat, TPDO silence, the drives' own
    #: CAN heartbeat error 0x8130, the bus down) allowed per ``auto_recover_window_s``; 0 = every
    #: fault waits for ``recover()``. A fault of any other kind (following error, overcurrent,
    #: limit sensor, a reboot) always waits for ``recover()``.
    auto_recover_max: int = 3
    auto_recover_window_s: float = 60.0  #: the window of ``auto_recover_max`` [s]
    #: A communication outage longer than this (from the fault to every drive answering again)
    #: is not recovered automatically [s]
    auto_recover_max_outage_s: float = 5.0
    #: A command farther than ``max_rate`` x (time since the last accepted command) + this from
    #: that command, while it is fresh (within ``command_timeout_s``), is rejected as a jump no
    #: producer within the cable speed limit makes [m]; 0 = no such check
    max_command_jump_m: float = 0.05

    @classmethod
    def from_sam_config(cls, cfg: SamConfig | None = None, **overrides: object) -> DriverConfig:
        """Defaults from ``config/sam.yaml`` (node ids, bitrate, bus budget, winch limits)."""
        c = cfg if cfg is not None else load_config()
        # The target profile stays inside what the motor can do (90 % of its speed, 80 % of the
        # acceleration): the drive's demand then never runs away from the motor (0x8611).
        # load_config() gives the motor limits in SI (rad/s, rad/s^2): cable [m] per motor [rad].
        m_per_rad = c.winch.increments_per_turn / (2.0 * math.pi) / c.winch.increments_per_meter
        base = cls(node_ids=tuple(c.can.node_ids), bitrate=c.can.bitrate, max_bus_load=c.can.max_bus_load,
                   following_error_window=c.winch.following_error_window,
                   limit_sensor_margin=c.winch.limit_sensor_margin,
                   max_rate=min(c.cable.max_rate, 0.9 * c.winch.motor_max_speed * m_per_rad),
                   max_accel=0.8 * c.winch.motor_max_acceleration * m_per_rad)
        return replace(base, **overrides)  # type: ignore[arg-type]

    def validate(self) -> DriverConfig:
        ids = self.node_ids
        if len(ids) != 3 or len(set(ids)) != len(ids) or any(not 1 <= i <= 127 for i in ids):
            raise ConfigurationError('node_ids', list(ids), 'three distinct CANopen node ids in 1..127 (cables 1..3)')
        if len(self.names) != len(ids):
            raise ConfigurationError('names', list(self.names), f'one name per node id ({len(ids)})')
        if not 10_000 <= self.bitrate <= 1_000_000:
            raise ConfigurationError('bitrate', self.bitrate, 'CANopen bit rates 10000..1000000 bit/s')
        if not (math.isfinite(self.sync_period_s) and 1e-4 <= self.sync_period_s <= 0.255):
            raise ConfigurationError('sync_period_s', self.sync_period_s, '0.0001..0.255 s')
        try:
            obj.interpolation_period(self.sync_period_s)
        except ValueError as exc:
            raise ConfigurationError('sync_period_s', self.sync_period_s, str(exc)) from exc
        if not (math.isfinite(self.heartbeat_period_s) and 0.01 <= self.heartbeat_period_s <= 10.0):
            raise ConfigurationError('heartbeat_period_s', self.heartbeat_period_s, '0.01..10 s')
        if not (math.isfinite(self.heartbeat_timeout_s)
                and 2 * self.heartbeat_period_s <= self.heartbeat_timeout_s <= 60.0):
            raise ConfigurationError('heartbeat_timeout_s', self.heartbeat_timeout_s,
                                     f'{2 * self.heartbeat_period_s:g}..60 s (at least 2 heartbeat periods)')
        if not (math.isfinite(self.command_timeout_s) and self.sync_period_s <= self.command_timeout_s <= 10.0):
            raise ConfigurationError('command_timeout_s', self.command_timeout_s, f'{self.sync_period_s:g}..10 s')
        if not (0.0 < self.max_bus_load <= 1.0):
            raise ConfigurationError('max_bus_load', self.max_bus_load, '(0, 1]')
        if not 1 <= self.tpdo2_divider <= 240:
            raise ConfigurationError('tpdo2_divider', self.tpdo2_divider, '1..240 (synchronous TPDO types)')
        if not 1 <= self.master_node_id <= 127 or self.master_node_id in ids:
            raise ConfigurationError('master_node_id', self.master_node_id, '1..127 and not a drive id')
        if self.following_error_window <= 0:
            raise ConfigurationError('following_error_window', self.following_error_window, '> 0 inc')
        if not (math.isfinite(self.max_rate) and self.max_rate > 0):
            raise ConfigurationError('max_rate', self.max_rate, '> 0 m/s')
        if not (math.isfinite(self.max_accel) and self.max_accel > 0):
            raise ConfigurationError('max_accel', self.max_accel, '> 0 m/s^2')
        if not 0 <= self.realtime_priority <= 99:
            raise ConfigurationError('realtime_priority', self.realtime_priority, '0 (off) or 1..99 (SCHED_FIFO)')
        spin_max = MAX_SPIN_FRACTION * self.sync_period_s
        if not (math.isfinite(self.sync_spin_s) and 0.0 <= self.sync_spin_s <= spin_max):
            raise ConfigurationError('sync_spin_s', self.sync_spin_s,
                                     f'0 (sleep to the slot) .. {spin_max:g} s ({MAX_SPIN_FRACTION:g} of sync_period_s)')
        if not 0 <= self.auto_recover_max <= 100:
            raise ConfigurationError('auto_recover_max', self.auto_recover_max, '0 (off) .. 100 per window')
        if not (math.isfinite(self.auto_recover_window_s) and 1.0 <= self.auto_recover_window_s <= 3600.0):
            raise ConfigurationError('auto_recover_window_s', self.auto_recover_window_s, '1..3600 s')
        if not (math.isfinite(self.auto_recover_max_outage_s)
                and self.heartbeat_period_s <= self.auto_recover_max_outage_s <= 600.0):
            raise ConfigurationError('auto_recover_max_outage_s', self.auto_recover_max_outage_s,
                                     f'{self.heartbeat_period_s:g}..600 s (at least one heartbeat period)')
        if not (math.isfinite(self.max_command_jump_m) and 0.0 <= self.max_command_jump_m <= 1.0):
            raise ConfigurationError('max_command_jump_m', self.max_command_jump_m, '0 (no check) .. 1 m')
        if self.eds_path and not Path(self.eds_path).is_file():
            raise ConfigurationError('eds_path', self.eds_path, 'an existing EDS file, or empty')
        return self

def bus_load_of(config: DriverConfig) -> BusLoad:
    """Computed bus load of the cyclic traffic ``config`` produces (docs/design.md §9 frame bits)."""
    return cyclic_bus_load(bitrate=config.bitrate, n_drives=len(config.node_ids),
                           sync_period_s=config.sync_period_s, rpdo_bytes=pdo.rpdo1().n_bytes,
                           tpdo_bytes=(pdo.tpdo1().n_bytes, pdo.tpdo2(config.tpdo2_divider).n_bytes),
                           tpdo_dividers=(1, config.tpdo2_divider), heartbeat_period_s=config.heartbeat_period_s)
