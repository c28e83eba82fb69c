"""The fault soak: the simulation-time graph, recorded, with a scripted drive fault every
``--interval`` of simulated time, ending with the platform level, every fault cleared and
nothing lost in the bag.

The graph is ``make demo``'s (``sam_bringup.graph``: hub, sam-sim with the emulated EPOS4 drives,
sam-winch-driver, sam-admittance, sam-wbc, sam-record; lockstep, 500 Hz), holding the arm at its
start pose. Every interval one fault of :data:`FAULTS` (in turn, on the drives in turn) is
injected through sam-sim's ``inject_fault`` parameter, as an integrator rehearses it, and
cleared as an operator would:

- ``following_error``, ``overcurrent``: latched by the drive and the driver; the driver's
  ``~/recover``;
- ``stop_heartbeat``: ``resume_heartbeat``; the driver re-enables by itself (a communication
  fault);
- ``limit_positive``: a limit sensor stuck on far from its end of the range, which the driver
  takes for a stuck sensor (latched); ``limit_normal``, then ``~/recover``.
- ``leave_bus``: the drive sends and receives nothing (a cut cable); the driver takes it for lost
  when its heartbeat stops, and the drive latches the master's heartbeat fault; ``rejoin_bus``,
  then ``~/recover`` (which reboots and reconfigures the lost drive).

Per fault the soak measures, in simulated time, how long until ``winch/status`` says the winches
are off (detection) and until every drive is enabled again (recovery), and the platform's
largest tilt meanwhile (ground truth). At the end: the platform level, every drive enabled with
no error, and the bag checked against the nodes' sent counts (``sam_bags.completeness``).
``make test`` runs a short one (``test/test_fault_soak.py``); ``sam-fault-soak --minutes 30``
the full one.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from sam_node.testing import claim_ros_domain, wait_for

#: (kind, how it is cleared, in order): 'recover' = the driver's ~/recover; any other step is the
#: sam-sim request that ends the condition
FAULTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ('following_error', ('recover',)), ('stop_heartbeat', ('resume_heartbeat',)), ('overcurrent', ('recover',)),
    ('limit_positive', ('limit_normal', 'recover')), ('leave_bus', ('rejoin_bus', 'recover')))
#: how long a fault is left in place before it is cleared [s of simulated time]
HOLD_S = 1.0
#: the loop's topics whose every message must be in the bag
LOOP_TOPICS = ('/sam/arm/joint_states', '/sam/platform/imu', '/sam/sim/ground_truth', '/sam/arm/effort_command',
               '/sam/wbc/platform_force', '/sam/wbc/state', '/sam/platform/reference', '/sam/winch/command',
               '/sam/winch/joint_states', '/sam/winch/status')


@dataclass
class FaultResult:
    kind: str
    drive: int
    injected_at_s: float  #: simulated time of the injection [s]
    detected_s: float  #: until winch/status said the winches are off [s of simulated time; to the ground truth's 10 ms]
    recovered_s: float  #: from the clearing until every drive was enabled again [s of simulated time]
    max_tilt_deg: float  #: the platform's largest tilt from the injection to the recovery [deg]


@dataclass
class FaultSoakResult:
    faults: list[FaultResult] = field(default_factory=list)
    sim_time_s: float = 0.0
    wall_s: float = 0.0
    final_tilt_deg: float = math.nan
    drives_ok: bool = False
    messages_sent: int = 0
    messages_missing: int = 0
    bag: str = ''

    @property
    def ok(self) -> bool:
        return (self.drives_ok and self.messages_missing == 0 and self.final_tilt_deg < 0.05
                and len(self.faults) > 0)


def _sim_s(monitor: Any) -> float:
    gt = monitor.get('sim/ground_truth')
    return 0.0 if gt is None else gt.header.stamp.sec + gt.header.stamp.nanosec * 1e-9


def _enabled(monitor: Any) -> bool:
    from sam_msgs.msg import DriveStatus

    st = monitor.get('winch/status')
    return bool(st is not None and st.enabled and all(d.state == DriveStatus.STATE_OPERATION_ENABLED
                                                       and d.error_code == 0 for d in st.drives))


def _inject(client: Any, request: str, timeout: float = 60.0) -> None:
    """Set sam-sim's ``inject_fault`` to ``request`` through ``client`` (an AsyncParameterClient of
    sam_sim); RuntimeError with its reason if refused."""
    from rclpy.parameter import Parameter

    if not client.wait_for_services(timeout_sec=timeout):
        raise RuntimeError('no sam_sim parameter services')
    future = client.set_parameters([Parameter('inject_fault', value=request)])
    wait_for(future.done, timeout, interval=0.01, message=f'sam-sim to answer inject_fault {request!r}')
    result = future.result().results[0]
    if not result.successful:
        msg = f'inject_fault {request!r} refused: {result.reason}'
        raise RuntimeError(msg)


def _wait_sim(monitor: Any, until: Callable[[], bool], sim_timeout_s: float, what: str,
              wall_timeout_s: float = 600.0) -> float:
    """Wait until ``until()``; return the simulated time it took. TimeoutError past either limit."""
    t0 = _sim_s(monitor)

    def done() -> bool:
        if until():
            return True
        if _sim_s(monitor) - t0 > sim_timeout_s:
            msg = f'{what}: not within {sim_timeout_s:g} s of simulated time'
            raise TimeoutError(msg)
        return False
    wait_for(done, wall_timeout_s, interval=0.005, message=what)
    return _sim_s(monitor) - t0


def run_fault_soak(sim_time_s: float, interval_s: float, out_dir: Path, *,
                   say: Callable[[str], None] = print) -> FaultSoakResult:
    """The soak (module doc): ``sim_time_s`` of simulated time, a fault every ``interval_s``."""
    from sam_bags.completeness import completeness
    from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop
    from sam_bringup.observe import Watch, settle

    res = FaultSoakResult(bag=str(out_dir / 'bag'))
    bag = out_dir / 'bag'
    monitor = Monitor()
    w0 = time.monotonic()
    try:
        with Graph(out_dir / 'logs', say=lambda m: None) as g:
            start_closed_loop(g, RunConfig('fault_soak', record=True), bag, monitor, timeout=300)
            from rclpy.parameter_client import AsyncParameterClient

            sim = AsyncParameterClient(monitor.node, 'sam_sim')
            t_start = _sim_s(monitor)
            k = 0
            while True:
                t_next = t_start + (k + 1) * interval_s
                if t_next + interval_s > t_start + sim_time_s + 1e-9:
                    break
                _wait_sim(monitor, lambda t=t_next: _sim_s(monitor) >= t, interval_s + 1.0, 'the next fault time')
                kind, clear = FAULTS[k % len(FAULTS)]
                drive = 1 + k % 3
                with Watch(monitor) as excursion:
                    t_inj = _sim_s(monitor)
                    _inject(sim, f'{kind} {drive}')
                    detected = _wait_sim(monitor, lambda: not _enabled(monitor), 5.0, f'{kind} on drive {drive} detected')
                    _wait_sim(monitor, lambda t=t_inj: _sim_s(monitor) >= t + HOLD_S, HOLD_S + 1.0, 'the fault held')
                    t_clear = _sim_s(monitor)
                    for step in clear:
                        if step == 'recover':
                            monitor.call_trigger('sam_winch_driver/recover', 60)
                        else:
                            _inject(sim, f'{step} {drive}')
                    _wait_sim(monitor, lambda: _enabled(monitor), 10.0,
                              f'every drive enabled again after {kind} on drive {drive}')
                    recovered = _sim_s(monitor) - t_clear
                r = FaultResult(kind, drive, round(t_inj - t_start, 3), round(detected, 4), round(recovered, 4),
                                round(excursion.tilt_deg, 4))
                res.faults.append(r)
                say(f'sam-fault-soak: t = {r.injected_at_s:7.2f} s  {kind:16s} drive {drive}: detected in '
                    f'{r.detected_s * 1e3:6.1f} ms, enabled again {r.recovered_s:5.2f} s after the clearing, '
                    f'max tilt {r.max_tilt_deg:.3f} deg')
                k += 1
            # the rest of the asked time after the last fault (the last interval holds none)
            end = t_start + sim_time_s
            _wait_sim(monitor, lambda: _sim_s(monitor) >= end, max(0.0, end - _sim_s(monitor)) + 1.0,
                      'the end of the soak')
            settle(monitor)
            gt = monitor.get('sim/ground_truth')
            res.final_tilt_deg = math.degrees(abs(gt.platform_tilt))
            res.drives_ok = _enabled(monitor)
            res.sim_time_s = _sim_s(monitor) - t_start
            sent = monitor.counted_window(LOOP_TOPICS)
            codes = g.stop_all()
            if codes.get('sam-record') != 0:
                msg = f'sam-record exited with {codes.get("sam-record")}'
                raise RuntimeError(msg)
    finally:
        monitor.close()
    report = completeness(bag, sent)
    res.messages_sent = sum(c.sent for c in report.values())
    res.messages_missing = sum(c.missing for c in report.values())
    res.wall_s = time.monotonic() - w0
    return res


def main(argv: Sequence[str] | None = None) -> int:
    summary = __doc__.split('\n\n')[0].replace('\n', ' ').replace('``', '')
    ap = argparse.ArgumentParser(prog='sam-fault-soak', description=summary)
    ap.add_argument('--minutes', type=float, default=30.0, help='simulated time to run [min] (default 30)')
    ap.add_argument('--interval', type=float, default=60.0, help='a fault every this long [s of simulated time] '
                                                                   '(default 60)')
    ap.add_argument('--out', type=Path, default=None, help='logs, bag and result.json here (default: a new temp dir)')
    args = ap.parse_args(argv)
    if args.minutes <= 0 or args.interval <= HOLD_S + 1.0:
        ap.error(f'--minutes must be > 0 and --interval > {HOLD_S + 1.0:g} s')
    out = args.out or Path(tempfile.mkdtemp(prefix='sam-fault-soak-'))
    out.mkdir(parents=True, exist_ok=True)
    domain = claim_ros_domain()  # a graph of its own, as make demo's: never on a fleet's domain
    print(f'sam-fault-soak: output in {out}; ROS_DOMAIN_ID={domain}, discovery on localhost only', flush=True)
    res = run_fault_soak(60.0 * args.minutes, args.interval, out)
    (out / 'result.json').write_text(json.dumps({**asdict(res), 'ok': res.ok}, indent=2) + '\n')
    print(f'sam-fault-soak: {len(res.faults)} faults in {res.sim_time_s:.0f} s of simulated time ({res.wall_s:.0f} s '
          f'wall); final tilt {res.final_tilt_deg:.4f} deg; drives {"OK" if res.drives_ok else "NOT OK"}; bag '
          f'{res.messages_sent - res.messages_missing} of {res.messages_sent} messages; {out / "result.json"}')
    return 0 if res.ok else 1


if __name__ == '__main__':
    sys.exit(main())
