"""Three emulated EPOS4 drives on a python-can bus until SIGINT/SIGTERM (for the multi-process tests).

Usage: ``python emulated_drives.py INTERFACE CHANNEL [initial length [m] ...]``; prints
``emulated drives ready`` once they are on the bus. (A stand-in for ``python -m sam_sim.epos4``
with only what the tests need.)
"""

from __future__ import annotations

import signal
import sys
import threading

from sam_sim.epos4 import Epos4Bank


def main(argv: list[str]) -> int:
    interface, channel = argv[0], argv[1]
    lengths = [float(x) for x in argv[2:]] or [0.83, 0.83, 0.83]
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with Epos4Bank.open(interface=interface, channel=channel, initial_lengths=lengths) as bank:
        bank.start_realtime(1e-3)
        print(f'emulated drives ready on {interface}:{channel}', flush=True)
        while not stop.wait(0.2):
            pass
    print('emulated drives stopped', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
