"""The three winch drives of SAM on one CAN bus: what the simulator and the driver tests host.

``Epos4Bank`` owns three :class:`~.drive.Epos4Drive` (node ids ``cfg.can.node_ids``, winch i =
node i) on one ``canopen.Network``, powers them up at the motor positions of given cable
lengths, advances them together and converts their positions back to cable lengths with
:class:`sam_description.Rigging`. :meth:`Epos4Bank.start_realtime` runs a wall-clock thread
calling :meth:`Epos4Bank.advance` (the standalone runner, ``python -m sam_sim.epos4``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from types import TracebackType
from typing import Any, Self

import can
import canopen
import numpy as np

from sam_description import Rigging, RiggingError, SamConfig, load_config
from sam_node.can_bus import open_can_bus

from .bus_guard import GuardedBus
from .drive import Epos4Drive
from .errors import Epos4ConfigError, Epos4InputError

logger = logging.getLogger(__name__)


class _SyncCounter(can.Listener):
    """Counts the SYNC frames (COB-ID 0x1005 of ``drive``) a python-can notifier delivers."""

    def __init__(self, drive: Epos4Drive, on_sync: Callable[[], None]) -> None:
        self._drive = drive
        self._on_sync = on_sync
        self.count = 0

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == self._drive._sync_cob and not (msg.is_error_frame or msg.is_remote_frame):
            self.count += 1
            self._on_sync()


class Epos4Bank:
    """Three emulated EPOS4 drives on one network.

    Args:
        network: a connected ``canopen.Network`` (the bank does not close it unless it created
            it, see :meth:`open`).
        node_ids: the drives' node ids, winch order (default ``cfg.can.node_ids``).
        initial_lengths: cable lengths (3,) [m] at power-up (default: IK of
            ``cfg.platform.nominal_position``); the motors start at the matching increments.
        config: SAM constants (default :func:`sam_description.load_config`).
        clock: wall clock of the drives' bus timers [s].
        power_on: boot the drives at once (boot-up frames on the bus).
    """

    #: Receive-thread wake-up period of networks created by :meth:`open` [s] (bounds close() time).
    NOTIFIER_CYCLE = 0.1

    def __init__(self, network: canopen.Network, *, node_ids: Sequence[int] | None = None,
                 initial_lengths: Sequence[float] | np.ndarray | None = None, config: SamConfig | None = None,
                 clock: Callable[[], float] = time.monotonic, power_on: bool = True) -> None:
        cfg = config if config is not None else load_config()
        ids = tuple(cfg.can.node_ids if node_ids is None else node_ids)
        if len(ids) != 3 or len(set(ids)) != 3 or not all(isinstance(i, int) and 1 <= i <= 127 for i in ids):
            raise Epos4ConfigError('node_ids', node_ids, 'three distinct node ids in 1..127')
        self.config = cfg
        self.rigging = Rigging.from_config(cfg)
        if initial_lengths is None:
            initial_lengths = self.rigging.ik(cfg.platform.nominal_position).lengths
        try:
            increments = self.rigging.lengths_to_increments(np.asarray(initial_lengths, dtype=float).reshape(3))
        except (RiggingError, ValueError) as exc:
            raise Epos4ConfigError('initial_lengths', initial_lengths, 'three finite cable lengths [m]') from exc
        self.network = network
        self._owns_network = False
        self._realtime: _RealtimeAdvancer | None = None
        self._drives: tuple[Epos4Drive, ...] = tuple(
            Epos4Drive(network, node_id, config=cfg, winch_index=i, initial_position=float(increments[i]),
                       clock=clock) for i, node_id in enumerate(ids))
        self._by_id = {d.node_id: d for d in self._drives}
        self._setpoint_event = threading.Event()
        self._sync_cv = threading.Condition()
        for d in self._drives:
            d.sync_listener = self._on_sync
        # The master's SYNCs as the bus carries them, counted after canopen has handed each one to
        # every drive (python-can calls a notifier's listeners in order, canopen's first). A drive
        # that left the bus or is rebooting misses SYNCs; the master's cycle goes on without it,
        # and so must a simulator in lockstep with that cycle.
        self._bus_syncs: _SyncCounter | None = None
        if network.notifier is not None:
            self._bus_syncs = _SyncCounter(self._drives[0], self._on_sync)
            network.notifier.add_listener(self._bus_syncs)
        if power_on:
            self.power_on()

    @classmethod
    def open(cls, *, interface: str = 'virtual', channel: str = 'sam', bitrate: int | None = None,
             **kwargs: Any) -> Epos4Bank:
        """Create a bank on its own network/bus (``sam_node.can_bus.open_can_bus``); closed with it."""
        network = canopen.Network()
        network.NOTIFIER_CYCLE = cls.NOTIFIER_CYCLE
        # guarded: a bus that dies is one state and one log line, not a traceback per thread and frame
        network.bus = GuardedBus(open_can_bus(interface, channel, bitrate=bitrate))
        network.connect()
        try:
            bank = cls(network, **kwargs)
        except BaseException:
            network.disconnect()
            raise
        bank._owns_network = True
        return bank

    # ---------------------------------------------------------------- access
    @property
    def drives(self) -> tuple[Epos4Drive, ...]:
        """The drives in winch order."""
        return self._drives

    @property
    def bus_lost(self) -> str:
        """Why the bank's own bus died ('' = it works, or the network is not the bank's)."""
        return getattr(self.network.bus, 'lost', '')

    @property
    def node_ids(self) -> tuple[int, ...]:
        return tuple(d.node_id for d in self._drives)

    def __getitem__(self, node_id: int) -> Epos4Drive:
        try:
            return self._by_id[node_id]
        except KeyError:
            msg = f'no drive with node id {node_id!r} (have {self.node_ids})'
            raise KeyError(msg) from None

    def __iter__(self) -> Iterator[Epos4Drive]:
        return iter(self._drives)

    def __len__(self) -> int:
        return len(self._drives)

    # ---------------------------------------------------------------- simulation
    def power_on(self) -> None:
        for d in self._drives:
            d.power_on()

    def advance(self, dt: float) -> None:
        """Advance every drive by ``dt`` [s] (see :meth:`Epos4Drive.advance`)."""
        for d in self._drives:
            d.advance(dt)

    def positions(self) -> np.ndarray:
        """Motor positions (3,) [inc], rounded (int64): 0x6064 of each drive minus its ``home_shift``
        (0 until a homing moves the reported zero)."""
        return np.array([math.floor(d.position + 0.5) for d in self._drives], dtype=np.int64)

    def cable_lengths(self) -> np.ndarray:
        """Actual cable lengths (3,) [m] from the (unrounded) motor positions, via Rigging."""
        return self.rigging.increments_to_lengths(np.array([d.position for d in self._drives]))

    def cable_rates(self) -> np.ndarray:
        """Actual cable rates (3,) [m/s]."""
        return self.rigging.increments_to_rates(np.array([d.velocity for d in self._drives]))

    def currents(self) -> np.ndarray:
        """Estimated motor currents (3,) [A]."""
        return np.array([d.current for d in self._drives])

    def set_cable_tensions(self, tensions: Sequence[float] | np.ndarray) -> None:
        """Cable tensions (3,) [N] acting on the spools (for the current estimate)."""
        t = np.asarray(tensions, dtype=float)
        if t.shape != (3,):
            raise Epos4InputError('tensions', tensions, 'three tensions [N]')
        for d, value in zip(self._drives, t, strict=True):
            d.set_cable_tension(float(value))

    # ---------------------------------------------------------------- the master's cycles
    def _on_sync(self) -> None:
        with self._sync_cv:
            self._sync_cv.notify_all()

    def sync_count(self) -> int:
        """The master's SYNCs on the bus since the bank was created, each counted once every drive
        on the bus has taken it. On a network without a notifier (its frames fed by hand): the SYNCs
        every drive has taken in NMT OPERATIONAL (the fewest of the three)."""
        if self._bus_syncs is not None:
            return self._bus_syncs.count
        return min(d.sync_count for d in self._drives)

    def wait_for_syncs(self, count: int, timeout: float, stop: Callable[[], bool] | None = None) -> bool:
        """Wait up to ``timeout`` [s, wall] until :meth:`sync_count` >= ``count`` (or ``stop()``).

        For a simulator in lockstep with the CANopen master: a step of simulated time is taken only
        once the master's SYNC of that period (after its RPDOs) has reached every drive.
        """
        deadline = time.monotonic() + timeout
        with self._sync_cv:
            while self.sync_count() < count:
                if stop is not None and stop():
                    return False
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return False
                self._sync_cv.wait(min(left, 0.1))
        return True

    def interpolation_period(self) -> float:
        """0x60C2 of the drives [s] (the SYNC period the master configured); the first drive's."""
        return self._drives[0]._ref_period

    # ---------------------------------------------------------------- SYNC-queued time
    def set_sync_queue(self, max_backlog_s: float | None) -> None:
        """Queue CSP set-points per SYNC on every drive (:meth:`Epos4Drive.set_sync_queue`).

        For a simulator advancing the drives in its own time while the master's SYNCs come in
        wall-clock time: a stall of the simulator followed by catch-up steps replays the real
        set-point sequence. ``None`` restores the default.
        """
        for d in self._drives:
            d.set_sync_queue(max_backlog_s)
            d.setpoint_event = self._setpoint_event if max_backlog_s is not None else None

    def wait_for_setpoints(self, timeout: float) -> bool:
        """Queued mode: wait up to ``timeout`` [s] until no drive is starved of set-points.

        For a simulator catching up after a stall: the SYNCs of the periods it is replaying were
        sent long ago, but the receive thread of this process may not have handled them yet
        (it competes for the interpreter with the stepping thread); stepping on would hold the
        reference as if the SYNCs were missing. Returns False on timeout (the master really
        sent none: its own stall).
        """
        ev = self._setpoint_event
        deadline = time.monotonic() + timeout
        while any(d.setpoint_starved for d in self._drives):
            ev.clear()
            if not any(d.setpoint_starved for d in self._drives):  # one arrived before the clear
                break
            left = deadline - time.monotonic()
            if left <= 0.0 or not ev.wait(left):
                return not any(d.setpoint_starved for d in self._drives)
        return True

    def set_sync_drain(self, keep: int | None) -> None:
        """Drain a latency backlog beyond ``keep`` set-points (:meth:`Epos4Drive.set_sync_drain`)."""
        for d in self._drives:
            d.set_sync_drain(keep)

    def resync_sync_queue(self) -> int:
        """Drop every drive's backlog but for its newest set-point (:meth:`Epos4Drive.resync_sync_queue`).

        Returns the largest number of set-points one drive dropped.
        """
        return max(d.resync_sync_queue() for d in self._drives)

    def sync_backlog(self) -> int:
        """Largest queued-set-point backlog of the drives [SYNC periods]."""
        return max(d.sync_backlog for d in self._drives)

    def sync_stats(self) -> dict[str, int]:
        """Queued mode counters summed over the drives: ``overflows``, ``resyncs``, ``dropped``."""
        return {'overflows': sum(d.sync_overflows for d in self._drives),
                'resyncs': sum(d.sync_resyncs for d in self._drives),
                'dropped': sum(d.sync_targets_dropped for d in self._drives)}

    def error_codes(self) -> list[int]:
        """0x603F of each drive (0 = no fault), winch order."""
        return [d.error_code for d in self._drives]

    # ---------------------------------------------------------------- real time
    def start_realtime(self, period: float = 1e-3, *, max_step: float = 0.05, sync_locked: bool = True) -> None:
        """Call :meth:`advance` from a thread every ``period`` [s] with the wall-clock dt.

        A dt longer than ``max_step`` [s] (the thread was starved) is cut to it: simulated
        motion then lags wall-clock time instead of jumping. ``sync_locked`` (default) steps
        CSP motion at each SYNC instead (:meth:`Epos4Drive.set_sync_locked`), so that the
        emulator's own scheduling jitter does not show up as following errors; it is switched
        off again by :meth:`stop_realtime`.
        """
        if not (math.isfinite(period) and 1e-4 <= period <= 0.1):
            raise Epos4ConfigError('period', period, '1e-4..0.1 s')
        if not (math.isfinite(max_step) and max_step >= period):
            raise Epos4ConfigError('max_step', max_step, f'>= period ({period} s)')
        if self._realtime is not None:
            return
        for d in self._drives:
            d.set_sync_locked(sync_locked)
        self._realtime = _RealtimeAdvancer(self, period, max_step)
        self._realtime.start()

    def stop_realtime(self) -> None:
        """Stop the real-time thread; motion is again advanced only by :meth:`advance`."""
        if self._realtime is not None:
            self._realtime.stop()
            self._realtime = None
            for d in self._drives:
                d.set_sync_locked(False)

    @property
    def realtime_running(self) -> bool:
        return self._realtime is not None and self._realtime.is_alive()

    def close(self) -> None:
        """Stop the real-time thread, take the drives off the network, close an owned bus."""
        self.stop_realtime()
        notifier = self.network.notifier
        if self._bus_syncs is not None and notifier is not None and self._bus_syncs in notifier.listeners:
            notifier.remove_listener(self._bus_syncs)
        self._bus_syncs = None
        for d in self._drives:
            d.close()
        if self._owns_network:
            self._owns_network = False
            self.network.disconnect()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class _RealtimeAdvancer(threading.Thread):
    """Wall-clock driver of :meth:`Epos4Bank.advance` (absolute deadlines, no drift)."""

    def __init__(self, bank: Epos4Bank, period: float, max_step: float) -> None:
        super().__init__(name='epos4-realtime', daemon=True)
        self._bank, self._period, self._max_step = bank, period, max_step
        self._stop_event = threading.Event()
        self.steps = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        last = time.monotonic()
        deadline = last + self._period
        while not self._stop_event.is_set():
            wait = deadline - time.monotonic()
            if wait > 0 and self._stop_event.wait(wait):
                break
            now = time.monotonic()
            dt = min(now - last, self._max_step)
            last = now
            deadline += self._period
            if deadline < now:
                deadline = now + self._period
            if dt <= 0.0:
                continue
            try:
                self._bank.advance(dt)
            except Exception as exc:  # kept and logged: the runner reports it and exits non-zero
                self.error = exc
                logger.exception('EPOS4 real-time advance failed')
                break
            self.steps += 1

    def stop(self) -> None:
        self._stop_event.set()
        if self is not threading.current_thread():
            self.join(timeout=5.0)
