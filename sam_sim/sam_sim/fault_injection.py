"""Fault injection into the emulated drives from outside the process: the ``inject_fault`` parameter.

An integrator rehearses a drive fault on the running graph by setting one run-time parameter of
``sam-sim`` (no new interface: every ROS client can set a parameter, and the set-parameters
response carries the refusal's reason)::

    ros2 param set /sam/sam_sim inject_fault "following_error 2"

The value is ``"<kind> <drive>"``: a kind of :data:`KINDS` and a drive's CAN node id, or ``all``.
The request is checked before anything is done: an unknown kind or drive, or a simulator without
emulated drives (``winches:=ideal`` / ``frozen``), refuses the set with a reason naming it and
changes nothing. An accepted request acts at once on the drive objects (the same calls as
:class:`~sam_sim.epos4.faults.FaultInjection`), so the drive's EMCY frame, CiA 402 fault state or
silence is on the bus when the set-parameters call returns. The empty string does nothing (the
parameter's value is the last request, nothing more).

The CiA 402 faults (``following_error``, ``overcurrent``) are latched by the drive as on the
hardware: the CAN master clears them (``sam-winch-driver``'s ``~/recover``: fault reset, then
re-enable). What the simulator injected as a condition it also clears: ``rejoin_bus``,
``resume_heartbeat``, ``limit_normal``, ``unjam``, or ``clear`` for all four.

Without the ``ros2`` CLI (rclpy from PyPI): ``python -m sam_sim.fault_injection following_error 2``
sets the parameter through rclpy and prints the answer (:func:`main`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

#: the parameter of sam-sim that takes the requests
PARAMETER = 'inject_fault'


def _limit(stuck: str | None) -> Callable[[Any], None]:
    return lambda d: d.set_limit_sensor_stuck(stuck)


def _clear(d: Any) -> None:
    d.rejoin_bus()
    d.resume_heartbeat()
    d.set_limit_sensor_stuck(None)
    d.set_jammed(False)


#: kind -> (what it does, the drive call)
KINDS: dict[str, tuple[str, Callable[[Any], None]]] = {
    'following_error': ('CiA 402 fault 0x8611 (EMCY), power stage off; cleared by the master',
                        lambda d: d.inject_following_error()),
    'overcurrent': ('CiA 402 fault 0x2310 (EMCY), power stage off; cleared by the master',
                    lambda d: d.inject_overcurrent()),
    'leave_bus': ('the drive sends and receives nothing (a cut cable); undone by rejoin_bus',
                  lambda d: d.leave_bus()),
    'rejoin_bus': ('the drive is on the bus again', lambda d: d.rejoin_bus()),
    'stop_heartbeat': ('the drive stops its heartbeat (all else works); undone by resume_heartbeat',
                       lambda d: d.stop_heartbeat()),
    'resume_heartbeat': ('the drive produces its heartbeat again', lambda d: d.resume_heartbeat()),
    'limit_negative': ('the negative limit sensor stuck on (trips); undone by limit_normal', _limit('negative')),
    'limit_positive': ('the positive limit sensor stuck on (trips); undone by limit_normal', _limit('positive')),
    'limit_off': ('both limit sensors never trip; undone by limit_normal', _limit('off')),
    'limit_normal': ('the limit sensors read the cable position again', _limit(None)),
    'jam': ('the spool blocked: the motor stalls, the following error builds up; undone by unjam',
            lambda d: d.set_jammed(True)),
    'unjam': ('the spool turns again', lambda d: d.set_jammed(False)),
    'clear': ('rejoin_bus, resume_heartbeat, limit_normal and unjam', _clear),
}


def usage() -> str:
    """The accepted requests, one kind a line."""
    width = max(map(len, KINDS))
    return '\n'.join(f'  {k:<{width}}  {what}' for k, (what, _) in KINDS.items())


class FaultRequestError(ValueError):
    """A request that names no known kind or drive (the set-parameters refusal's reason)."""


class FaultInjector:
    """Applies ``"<kind> <drive>"`` requests to ``drives`` (emulated EPOS4 drives by node id).

    ``drives`` None: the simulator has none (every request but the empty one is refused).
    """

    def __init__(self, drives: Sequence[Any] | None) -> None:
        self._drives = {int(d.node_id): d for d in drives} if drives is not None else None
        self.injected: list[str] = []  #: the requests applied, in order

    def parse(self, request: object) -> tuple[str, list[Any]]:
        """The kind and the drives of ``request``, or :class:`FaultRequestError` saying what is wrong."""
        if not isinstance(request, str):
            raise FaultRequestError(f'{PARAMETER} takes a string "<kind> <drive>", got {request!r}')
        words = request.split()
        if self._drives is None:
            raise FaultRequestError(f'{PARAMETER}: no emulated drives in this simulator (winches:=epos4 has them)')
        ids = ', '.join(map(str, sorted(self._drives)))
        if len(words) != 2:
            raise FaultRequestError(f'{PARAMETER} = {request!r}: expected "<kind> <drive>", e.g. '
                                    f'"following_error {min(self._drives)}"; kinds: {", ".join(KINDS)}; '
                                    f'drives: {ids} or all')
        kind, drive = words
        if kind not in KINDS:
            raise FaultRequestError(f'{PARAMETER}: unknown fault kind {kind!r}; kinds: {", ".join(KINDS)}')
        if drive == 'all':
            return kind, list(self._drives.values())
        try:
            d = self._drives[int(drive)]
        except (ValueError, KeyError):
            raise FaultRequestError(f'{PARAMETER}: unknown drive {drive!r}; drives (CAN node ids): {ids} or all') from None
        return kind, [d]

    def apply(self, request: object) -> str:
        """Apply ``request`` (checked first: :class:`FaultRequestError`, nothing done); what was done."""
        if request == '':
            return 'nothing requested'
        kind, drives = self.parse(request)
        act = KINDS[kind][1]
        for d in drives:
            act(d)
        self.injected.append(str(request))
        return f'{kind} on drive{"s" if len(drives) > 1 else ""} {", ".join(str(d.node_id) for d in drives)}'


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sam_sim.fault_injection <kind> <drive> [--node /sam/sam_sim]``: one request."""
    import argparse

    ap = argparse.ArgumentParser(prog='python -m sam_sim.fault_injection', description=__doc__.split('\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog='kinds:\n' + usage())
    ap.add_argument('kind')
    ap.add_argument('drive', help='CAN node id of the drive, or all')
    ap.add_argument('--node', default='/sam/sam_sim', help='the simulator node (default /sam/sam_sim)')
    ap.add_argument('--timeout', type=float, default=10.0, help='wait this long for the node [s]')
    args, ros_args = ap.parse_known_args(argv)

    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    rclpy.init(args=['prog', *ros_args])
    node = rclpy.create_node('sam_sim_fault_injection')
    try:
        client = AsyncParameterClient(node, args.node)
        if not client.wait_for_services(timeout_sec=args.timeout):
            print(f'ERROR: no node {args.node} (is sam-sim running, on this ROS_DOMAIN_ID?)', file=sys.stderr)
            return 1
        request = f'{args.kind} {args.drive}'
        future = client.set_parameters([Parameter(PARAMETER, value=request)])
        rclpy.spin_until_future_complete(node, future, timeout_sec=args.timeout)
        if not future.done():
            print(f'ERROR: {args.node} did not answer within {args.timeout:g} s', file=sys.stderr)
            return 1
        result = future.result().results[0]
        if not result.successful:
            print(f'ERROR: {result.reason}', file=sys.stderr)
            return 1
        print(f'{args.node}: {PARAMETER} = {request!r} done')  # (rclpy drops a success's reason)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
