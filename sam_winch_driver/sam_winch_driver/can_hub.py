"""``sam-can-hub``: one CAN bus shared by processes on a machine without SocketCAN.

python-can-remote's websocket server, bound to 127.0.0.1 only, with the ``virtual`` backend on
one channel for every client: each connecting process (the driver, the emulated drives, a bus
monitor) gets its own ``virtual`` bus in the server, and python-can's virtual backend delivers
every frame to all the others. Clients open ``can.Bus(interface='remote', channel=hub.url)``.

Run ``sam-can-hub [--port 54701]``; it prints the URL to use and stops cleanly on SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import uuid
from collections.abc import Sequence
from types import FrameType
from typing import Self

from can_remote import DEFAULT_PORT, RemoteServer
from sam_node.cli import plain_text

HOST = '127.0.0.1'  #: never another interface: the hub has no authentication


class CanHub:
    """The hub server in a background thread (context manager).

    Args:
        port: TCP port on 127.0.0.1; 0 picks a free one (see :attr:`url`).
        channel: name of the virtual channel every client is joined to (unique by default, so
            two hubs in one process do not share frames).
    """

    def __init__(self, port: int = DEFAULT_PORT, *, channel: str | None = None) -> None:
        if not 0 <= port <= 65535:
            msg = f'port must be in 0..65535, got {port}'
            raise ValueError(msg)
        self.channel = channel or f'sam-can-hub-{uuid.uuid4().hex[:8]}'
        # Server-side settings override whatever a client asks for: every client lands on the
        # same virtual channel, whatever interface/channel it requested.
        self.server = RemoteServer(HOST, port, interface='virtual', channel=self.channel)
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self.server.server_port)

    @property
    def url(self) -> str:
        """Channel string for ``can.Bus(interface='remote', channel=...)``."""
        return f'ws://{HOST}:{self.port}/'

    def start(self) -> CanHub:
        self._thread = threading.Thread(target=self.server.serve_forever, kwargs={'poll_interval': 0.1},
                                        name='sam-can-hub', daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._thread is not None:
            self.server.shutdown()
            self._thread.join(2.0)
            self._thread = None
        self.server.server_close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def command(port: int = DEFAULT_PORT, *, verbose: bool = False, realtime_priority: int = 0) -> int:
    """Run the hub until SIGINT/SIGTERM; returns the exit code.

    ``realtime_priority`` > 0: every thread (the server's and each client's, created later, inherit
    it) under SCHED_FIFO at that priority: the hub stands for a CAN bus, which a loaded machine
    must not delay (:mod:`sam_node.realtime`).
    """
    from sam_node.realtime import make_process_realtime

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format='[sam-can-hub] %(message)s')
    why = make_process_realtime(realtime_priority)
    if why:
        print(f'sam-can-hub: WARNING: --realtime-priority {realtime_priority}: {why}', file=sys.stderr, flush=True)
    try:
        hub = CanHub(port)
    except (OSError, ValueError) as exc:
        print(f'ERROR: cannot listen on {HOST}:{port}: {exc}', file=sys.stderr)
        return 1
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    with hub:
        print(f'sam-can-hub: CAN hub on {hub.url} (virtual bus shared by every client)\n'
              f'  driver: sam-winch-driver --ros-args -p interface:=remote -p channel:={hub.url}\n'
              f'  drives: python -m sam_sim.epos4 --interface remote --channel {hub.url}', flush=True)
        while not stop.wait(0.5):
            pass
        print('sam-can-hub: shutting down', flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='sam-can-hub', description=plain_text(__doc__.split('\n\n')[0]))
    ap.add_argument('-p', '--port', type=int, default=DEFAULT_PORT,
                    help=f'TCP port on {HOST} (default {DEFAULT_PORT}; 0 = any free port)')
    ap.add_argument('-v', '--verbose', action='store_true', help='log client connections')
    ap.add_argument('--realtime-priority', type=int, default=0, metavar='N',
                    help='SCHED_FIFO priority 1..98 of every thread (needs root or CAP_SYS_NICE); 0 = normal '
                         'scheduling (default)')
    args = ap.parse_args(argv)
    from sam_node.realtime import validate_priority

    try:
        validate_priority(args.realtime_priority)
    except ValueError as exc:
        ap.error(str(exc))
    return command(args.port, verbose=args.verbose, realtime_priority=args.realtime_priority)


if __name__ == '__main__':
    sys.exit(main())
