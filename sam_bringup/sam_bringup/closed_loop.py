"""The whole SAM loop in one process, without ROS: for scenario tests and benchmarks.

    physics (sam_sim.physics) ──q, q̇──► WBC core (sam_wbc.controller)
        ▲                                  │ τ_m ──────────────────────────► physics (arm)
        │                                  │ τ_p
        │                                  ▼
        │                         admittance core (sam_admittance) ── x_p^des, ẋ_p^des ──► WBC
        │                                  │ cable lengths + rates (IK)
        │                                  ▼
        │                         driver core (sam_winch_driver.WinchDriver) ══ virtual CAN ══╗
        └── FK(actual lengths) ◄── 3 emulated EPOS4 drives (sam_sim.epos4.Epos4Bank) ◄═══════╝

One :meth:`ClosedLoop.step` is one control period = one physics step: the WBC runs on the
state at t_k with the admittance reference of t_k; the admittance integrates τ_p to t_k+1
and its IK lengths go to the driver, whose cycle sends one RPDO per drive and the SYNC; the
drives take the target at the SYNC and move over [t_k, t_k+1] inside the physics step; their
TPDOs go back to the driver.

Determinism. After start-up (NMT boot and SDO configuration need the python-can notifier
threads and the wall clock) the notifier threads are stopped and both ends of the virtual bus
are pumped in this thread, in a fixed order, and every clock (driver supervision, drives' bus
timers) switches to the simulation clock. A run is then a pure function of its inputs:
two runs are bit-identical, and the loop runs as fast as the CPU allows.

``link='ideal'`` replaces driver + CAN + drives by :class:`~sam_sim.winches.IdealWinches`
(the admittance lengths tracked within the cable rate/acceleration limits) — useful to tell a
controller problem from a CAN one.

"Winches off" (``winches_enabled=False``): the WBC's COM task is disabled (platform treated as
locked), the admittance holds, the drives stay disabled with their brakes on: the cable
lengths are frozen, as in the paper's comparison experiment.
"""

from __future__ import annotations

import collections
import itertools
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from types import TracebackType
from typing import Self

import can
import numpy as np
import pinocchio as pin
from sam_admittance.admittance import Admittance, AdmittanceConfig
from sam_description.model import load_full_model
from sam_sim.epos4 import Epos4Bank
from sam_sim.errors import SimConfigError, SimError
from sam_sim.physics import GroundTruth, PhysicsParams, SamPhysics
from sam_sim.winches import IdealWinches, WinchBackend
from sam_wbc.config import WbcConfig
from sam_wbc.controller import WholeBodyController
from sam_winch_driver.config import DriverConfig
from sam_winch_driver.driver import WinchDriver
from sam_winch_driver.status import Mode

from sam_description import Rigging, SamConfig, load_config

LINKS = ('can', 'ideal')
_channel_ids = itertools.count()


class ClosedLoopError(SimError):
    """The in-process loop could not start or lost its winches."""


@dataclass
class Trace:
    """Ground truth sampled every ``every`` steps (arrays grow as the loop runs)."""

    t: list[float] = field(default_factory=list)
    com_offset: list[np.ndarray] = field(default_factory=list)  #: COM − A, world axes [m]
    com_rigging: list[np.ndarray] = field(default_factory=list)  #: COM − A in frame ``rigging`` [m]
    tilt: list[float] = field(default_factory=list)  #: platform tilt [rad]
    x_p: list[np.ndarray] = field(default_factory=list)  #: actual platform translation [m]
    x_des: list[np.ndarray] = field(default_factory=list)  #: admittance reference [m]
    ee_error: list[np.ndarray] = field(default_factory=list)  #: WBC EE error (position [m], rotation [rad])
    lengths: list[np.ndarray] = field(default_factory=list)  #: actual cable lengths [m]

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name))

    def horizontal_com(self, frame: str = 'rigging') -> np.ndarray:
        """Horizontal COM offset from A [m] per sample.

        ``frame='rigging'``: in the cable tripod's frame (the platform frame's axes), i.e. with the
        platform taken as level — what the controller regulates and what the post-hoc FK
        analysis of measured lengths + arm joints computes (the paper's metric).
        ``frame='world'``: from the vertical through A; in a static equilibrium this is 0 whatever
        the control does (the platform tilts until the COM hangs under A), so it measures dynamics.
        """
        c = self.array('com_rigging' if frame == 'rigging' else 'com_offset')
        return np.hypot(c[:, 0], c[:, 1]) if len(c) else np.zeros(0)


class _Clock:
    """Wall clock during start-up, then the simulation clock (continuous at the switch)."""

    def __init__(self) -> None:
        import time

        self._wall = time.monotonic
        self._sim: Callable[[], float] | None = None
        self._offset = 0.0

    def __call__(self) -> float:
        return self._wall() if self._sim is None else self._offset + self._sim()

    def switch_to(self, sim_time: Callable[[], float]) -> None:
        self._offset = self._wall() - sim_time()
        self._sim = sim_time


class _PairBus(can.BusABC):
    """One end of an in-process point-to-point CAN link (a python-can bus, no copies, no threads).

    python-can's ``virtual`` interface deep-copies every frame and serves any number of
    listeners; the closed loop needs exactly two ends and delivers every frame before its
    sender touches its buffers again, so a deque per end is enough. Blocking ``recv`` (for the
    notifier threads during start-up) waits on a condition variable.
    """

    def __init__(self, name: str) -> None:
        super().__init__(channel=name)
        self.queue: collections.deque = collections.deque()
        self._cv = threading.Condition()
        self.peer: _PairBus | None = None
        self.channel_info = name

    @classmethod
    def pair(cls, name: str) -> tuple[_PairBus, _PairBus]:
        a, b = cls(f'{name}/a'), cls(f'{name}/b')
        a.peer, b.peer = b, a
        return a, b

    def send(self, msg: object, timeout: float | None = None) -> None:
        peer = self.peer
        with peer._cv:  # type: ignore[union-attr]
            peer.queue.append(msg)  # type: ignore[union-attr]
            peer._cv.notify()  # type: ignore[union-attr]

    def _recv_internal(self, timeout: float | None) -> tuple[object | None, bool]:
        with self._cv:
            if not self.queue and timeout != 0:
                self._cv.wait(timeout)
            return (self.queue.popleft() if self.queue else None), False



class _Pump:
    """Delivers the frames waiting on one bus end to its canopen network, in this thread."""

    def __init__(self, bus: _PairBus, network: object) -> None:
        self.bus, self.network = bus, network
        self.frames = 0

    def __call__(self) -> int:
        n = 0
        q = self.bus.queue
        listeners = self.network.listeners  # type: ignore[attr-defined]
        while q:
            msg = q.popleft()
            for listener in listeners:
                listener.on_message_received(msg)
            n += 1
        self.frames += n
        return n


class ClosedLoop:
    """Simulator + WBC + admittance + winch driver + emulated drives, stepped together.

    Args:
        winches_enabled: False = the paper's "winches off" (module doc).
        link: 'can' (driver + 3 EPOS4 on a virtual CAN bus) or 'ideal' (no CAN).
        dt: control period = physics step [s].
        q_arm: initial arm configuration [rad] (default ``cfg.arm.home_position``).
        x_p: initial platform position [m] (default ``cfg.platform.nominal_position``), or
            ``'balanced'``: the nominal height with the COM of the initial arm pose under A
            (the platform starts level, at rest).
        crane_damping, hook_damping: pendulum damping [N m s/rad] (default sam.yaml).
        wbc_config: WBC gains (default ``WbcConfig.from_description``); ``com_task_enabled``
            is forced to ``winches_enabled``.
        config: SAM constants.
    """

    def __init__(self, *, winches_enabled: bool = True, link: str = 'can', dt: float = 1e-3,
                 q_arm: np.ndarray | None = None, x_p: np.ndarray | str | None = None,
                 crane_damping: float | None = None, hook_damping: float | None = None,
                 wbc_config: object | None = None, config: SamConfig | None = None) -> None:
        if link not in LINKS:
            raise SimConfigError('link', link, f'one of {list(LINKS)}')
        cfg = config if config is not None else load_config()
        self.cfg = cfg
        self.dt = float(dt)
        self.link = link
        self.winches_enabled = bool(winches_enabled)
        self.rigging = Rigging.from_config(cfg)
        model = load_full_model(cfg)
        if isinstance(x_p, str):
            if x_p != 'balanced':
                raise SimConfigError('x_p', x_p, "a position (3,) [m], None or 'balanced'")
            probe = SamPhysics(model=model, q_arm=q_arm)
            x0 = probe.balanced_platform_position(q_arm)
        else:
            x0 = np.array(cfg.platform.nominal_position if x_p is None else x_p, dtype=float)
        lengths0 = self.rigging.ik(x0).lengths
        self.clock = _Clock()
        self.driver = None
        self.bank = None
        self._pumps: list[_Pump] = []
        self._buses: list[object] = []
        self.ideal: IdealWinches | None = None
        self.physics: SamPhysics | None = None  # type: ignore[assignment]
        # Everything slow first: once the drives run on the simulation clock nothing may stall.
        wcfg = wbc_config if wbc_config is not None else WbcConfig.from_description(cfg)
        self.wbc = WholeBodyController(replace(wcfg, com_task_enabled=self.winches_enabled))  # type: ignore[type-var]
        self.admittance = Admittance(AdmittanceConfig.from_description(cfg, rate_hz=1.0 / self.dt), self.rigging, x0)
        winches: WinchBackend
        if link == 'can':
            winches = self._start_can(lengths0)
        else:
            self.ideal = IdealWinches(lengths0, config=cfg)
            self.ideal.set_brake(not self.winches_enabled)
            winches = self.ideal
        if link != 'can':
            self.clock.switch_to(self._sim_time)
        try:
            self.physics = SamPhysics(winches, model=model, params=PhysicsParams(
                dt=self.dt, crane_damping=crane_damping, hook_damping=hook_damping), q_arm=q_arm)
        except BaseException:
            self.close()
            raise
        self._trajectory = None
        self._trajectory_t0 = 0.0
        self.last_output = None
        self.trace = Trace()
        self.trace_every = 10
        self._enabling = False
        if link == 'can' and self.winches_enabled:
            try:
                self._enable_drives()
            except BaseException:
                self.close()
                raise

    def _sim_time(self) -> float:
        return 0.0 if self.physics is None else self.physics.t

    # ------------------------------------------------------------------ CAN set-up
    def _start_can(self, lengths0: np.ndarray) -> WinchBackend:
        import canopen

        bus_master, bus_drives = _PairBus.pair(f'sam-closed-loop-{next(_channel_ids)}')
        self._buses = [bus_master, bus_drives]
        try:
            net_drives = canopen.Network(bus_drives)
            net_drives.connect()
            self._net_drives = net_drives
            self.bank = Epos4Bank(net_drives, initial_lengths=lengths0, config=self.cfg, clock=self.clock)
            self.bank.start_realtime(self.dt)  # heartbeats during the boot (brakes on: nothing moves)
            dcfg = DriverConfig.from_sam_config(self.cfg, sync_period_s=self.dt)
            self.driver = WinchDriver(dcfg, bus_master, rigging=self.rigging, clock=self.clock)
            self.driver.start(thread=False)
            self.bank.stop_realtime()
            # Freeze time now (sim time 0 until the physics exists): stopping the notifier threads
            # below takes up to their 1 s receive timeout, which must not look like lost heartbeats.
            self.clock.switch_to(self._sim_time)
            # From here on: no notifier threads; both bus ends pumped in this thread (module doc).
            for net in (net_drives, self.driver.network):
                if net.notifier is not None:
                    net.notifier.stop(1.0)
            self._pumps = [_Pump(bus_drives, net_drives), _Pump(bus_master, self.driver.network)]
            self._pump_all()
        except BaseException:
            self.close()
            raise
        return self.bank

    def _pump_all(self) -> None:
        while sum(p() for p in self._pumps):
            pass

    def _enable_drives(self, timeout_s: float = 1.0) -> None:
        self.driver.enable(wait=False)
        self._enabling = True
        try:
            for _ in range(round(timeout_s / self.dt)):
                self.step()
                if self.driver.mode is Mode.ENABLED:
                    return
        finally:
            self._enabling = False
        msg = f'the drives did not reach OPERATION ENABLED within {timeout_s} s: {self.driver.status().message}'
        raise ClosedLoopError(msg)

    # ------------------------------------------------------------------ targets
    def set_ee_target(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """EE target in ``hook`` (position [m], rotation matrix hook <- ee)."""
        self._trajectory = None
        self.wbc.set_ee_target(np.asarray(position, dtype=float), np.asarray(rotation, dtype=float))

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The EE pose the WBC measured last (position [m], rotation), frame ``hook``."""
        if self.last_output is None:
            self.step()
        out = self.last_output
        return out.ee_position.copy(), out.ee_rotation.copy()

    def follow(self, trajectory: object) -> None:
        """Track a ``sam_wbc.trajectory.Trajectory`` (its time 0 = now)."""
        self._trajectory = trajectory
        self._trajectory_t0 = self.physics.t

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """One control period + one physics step (module doc)."""
        ph = self.physics
        ref = self.admittance.state
        if self._trajectory is not None:
            sample = self._trajectory.sample(ph.t - self._trajectory_t0)  # type: ignore[attr-defined]
            x, y, z, w = sample.pose.orientation
            # the path's own velocity (translation only: the paths hold the orientation)
            self.wbc.set_ee_target(sample.pose.position, pin.Quaternion(w, x, y, z).toRotationMatrix(),
                                   np.concatenate((sample.velocity, np.zeros(3))))
        out = self.wbc.step(ph.q_arm, ph.v_arm, ref.position, ref.velocity, ref.acceleration)
        self.last_output = out
        if self.winches_enabled and not self._enabling:
            st = self.admittance.step(out.platform_force)
        else:  # winches off, or the drives not enabled yet: the reference stays where the platform is
            st = self.admittance.hold()
        if self.driver is not None:
            if self.winches_enabled:
                self.driver.command(st.lengths, st.length_rates)
            self.driver.cycle(self.clock())
            self._pump_all()  # drives: RPDOs, then the SYNC latches the targets
        elif self.ideal is not None and self.winches_enabled:
            self.ideal.command(st.lengths, st.length_rates)
        ph.step(out.arm_torque)
        if self._pumps:
            self._pump_all()  # driver: TPDOs of the new positions
        if ph.steps % self.trace_every == 0:
            self._record(out)

    def run(self, seconds: float, callback: Callable[[ClosedLoop], None] | None = None) -> None:
        """Step for ``seconds`` of sim time, calling ``callback(self)`` after every step."""
        for _ in range(round(seconds / self.dt)):
            self.step()
            if callback is not None:
                callback(self)

    def _record(self, out: object) -> None:
        ph = self.physics
        com, hook, com_rig, tilt = ph.com_summary()
        tr = self.trace
        tr.t.append(ph.t)
        tr.com_offset.append(com - hook)
        tr.com_rigging.append(com_rig)
        tr.tilt.append(tilt)
        tr.x_p.append(ph.x_p.copy())
        tr.x_des.append(self.admittance.state.position.copy())
        tr.ee_error.append(np.asarray(out.ee_error, dtype=float).copy())  # type: ignore[attr-defined]
        tr.lengths.append(ph.cable_lengths.copy())

    def ground_truth(self) -> GroundTruth:
        return self.physics.ground_truth()

    def digest(self) -> str:
        """SHA-256 of the exact physics state (bit-identical runs have equal digests)."""
        import hashlib

        h = hashlib.sha256()
        for a in (self.physics.q, self.physics.v, self.physics.cable_lengths):
            h.update(np.ascontiguousarray(a, dtype=float).tobytes())
        return h.hexdigest()

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        """Stop the driver and the drives, leave the bus."""
        driver, self.driver = self.driver, None
        if driver is not None:
            import contextlib

            import can

            # the driver's clean stop talks SDO: give both ends their notifier threads back
            for bus, net in ((self._buses[1], getattr(self, '_net_drives', None)), (self._buses[0], driver.network)):
                if net is not None:
                    net.notifier = can.Notifier(bus, net.listeners, 0.1)
            with contextlib.suppress(Exception):
                driver.stop()
        bank, self.bank = self.bank, None
        if bank is not None:
            bank.close()
        net = getattr(self, '_net_drives', None)
        if net is not None:
            import contextlib

            with contextlib.suppress(Exception):
                net.disconnect()
            self._net_drives = None
        for bus in self._buses:
            bus.shutdown()  # type: ignore[attr-defined]
        self._buses = []

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def horizontal_com_mm(loop: ClosedLoop) -> float:
    """Current horizontal distance of the COM from the vertical through A [mm]."""
    c = loop.ground_truth().com_offset_hook
    return 1e3 * math.hypot(c[0], c[1])
