"""Standalone emulated drives: ``python -m sam_sim.epos4 --interface remote --channel ws://127.0.0.1:PORT/``.

Runs the three emulated EPOS4 (``cfg.can.node_ids``) on one python-can bus with a wall-clock
thread calling ``advance(dt)`` every ``--period-ms``, so that a CANopen master in another
process (the winch driver) can be tested against them. Stop with Ctrl-C / SIGTERM.

Examples::

    sam-can-hub &                                    # python-can-remote server on 127.0.0.1
    python -m sam_sim.epos4 --interface remote --channel ws://127.0.0.1:54701/
    python -m sam_sim.epos4 --interface socketcan --channel vcan0
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType

from .bank import Epos4Bank
from .errors import Epos4Error


def command(*, interface: str, channel: str, bitrate: int | None = None, node_ids: Sequence[int] | None = None,
            initial_lengths: Sequence[float] | None = None, period_ms: float = 1.0, sync_locked: bool = True,
            stop: threading.Event | None = None) -> int:
    """Run the drives until ``stop`` is set (or SIGINT/SIGTERM); return the exit code."""
    stop = stop if stop is not None else threading.Event()
    try:
        bank = Epos4Bank.open(interface=interface, channel=channel, bitrate=bitrate, node_ids=node_ids,
                              initial_lengths=initial_lengths)
    except Epos4Error as exc:
        print(f'ERROR: {exc}', file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - python-can / websocket errors: report, do not trace back
        print(f'ERROR: cannot open the CAN bus {interface!r} {channel!r}: {exc}', file=sys.stderr)
        return 1
    try:
        try:
            bank.start_realtime(period_ms / 1000.0, sync_locked=sync_locked)
        except Epos4Error as exc:
            print(f'ERROR: {exc}', file=sys.stderr)
            return 1
        lengths = ', '.join(f'{x:.4f}' for x in bank.cable_lengths())
        print(f'EPOS4 emulator: nodes {list(bank.node_ids)} on {interface} {channel}, '
              f'cable lengths [{lengths}] m, advancing every {period_ms:g} ms (Ctrl-C to stop)', flush=True)
        while not stop.wait(0.2):
            if not bank.realtime_running:
                print('ERROR: the real-time advance thread stopped (see the log above)', file=sys.stderr)
                return 1
        return 0
    finally:
        bank.close()
        print('EPOS4 emulator: closed', flush=True)


def _positive_ms(text: str) -> float:
    value = float(text)
    if not 0.1 <= value <= 100.0:
        msg = f'{value} ms is outside 0.1..100 ms'
        raise argparse.ArgumentTypeError(msg)
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m sam_sim.epos4', description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--interface', default='virtual',
                        help='CAN interface: virtual, udp_multicast (channel GROUP:PORT), remote (sam-can-hub), socketcan (default virtual)')
    parser.add_argument('--channel', default='sam',
                        help='python-can channel, e.g. ws://127.0.0.1:54701/ for remote, can0 (default sam)')
    parser.add_argument('--bitrate', type=int, default=None, help='bit rate [bit/s] if the interface needs one')
    parser.add_argument('--node-ids', type=int, nargs=3, default=None, metavar='ID',
                        help='node ids of winches 1..3 (default cfg.can.node_ids)')
    parser.add_argument('--initial-lengths', type=float, nargs=3, default=None, metavar='M',
                        help='cable lengths at power-up [m] (default: IK of the nominal platform position)')
    parser.add_argument('--period-ms', type=_positive_ms, default=1.0, help='advance period [ms] (default 1)')
    parser.add_argument('--no-sync-lock', dest='sync_locked', action='store_false',
                        help='move CSP motion with the wall clock instead of one 0x60C2 period per SYNC')
    parser.add_argument('--log-level', default='WARNING', type=str.upper,
                        choices=['DEBUG', 'INFO', 'WARNING', 'ERROR'], help='Python log level (default WARNING)')
    args = parser.parse_args(argv)
    # This process is only the drives: hand the GIL over every 0.5 ms instead of 5 ms so that the
    # receive thread answers a SYNC promptly while the advance thread runs (less emulator jitter).
    sys.setswitchinterval(5e-4)
    logging.basicConfig(level=args.log_level, format='%(asctime)s %(name)s %(levelname)s: %(message)s')

    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    return command(interface=args.interface, channel=args.channel, bitrate=args.bitrate, node_ids=args.node_ids,
                   initial_lengths=args.initial_lengths, period_ms=args.period_ms, sync_locked=args.sync_locked,
                   stop=stop)


if __name__ == '__main__':
    sys.exit(main())
