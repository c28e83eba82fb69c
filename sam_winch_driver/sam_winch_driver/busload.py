"""CAN bus load of the driver's cyclic traffic, with worst-case bit stuffing (docs/design.md §9).

A classic CAN 2.0A data frame with ``n`` data bytes has ``8n + 47`` bits (SOF, 11-bit id, RTR,
IDE, r0, DLC, data, CRC 15, CRC delimiter, ACK slot and delimiter, EOF 7, intermission 3). Bit
stuffing applies to the ``34 + 8n`` bits from SOF to the end of the CRC; in the worst case one
stuff bit follows every four bits after the first, hence ``floor((34 + 8n - 1) / 4)`` extra bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


def frame_bits(n_bytes: int) -> int:
    """Worst-case length [bit] of a CAN 2.0A (11-bit id) data frame with ``n_bytes`` of data."""
    if not 0 <= n_bytes <= 8:
        msg = f'a classic CAN frame carries 0..8 data bytes, got {n_bytes}'
        raise ValueError(msg)
    return 8 * n_bytes + 47 + (34 + 8 * n_bytes - 1) // 4


@dataclass(frozen=True)
class Traffic:
    """One recurring frame: ``count`` frames of ``n_bytes`` every ``period_s`` seconds."""

    name: str
    n_bytes: int
    count: int
    period_s: float

    @property
    def bits_per_s(self) -> float:
        return self.count * frame_bits(self.n_bytes) / self.period_s


@dataclass(frozen=True)
class BusLoad:
    """The traffic of one configuration and its share of the bus at ``bitrate`` [bit/s]."""

    bitrate: int
    traffic: tuple[Traffic, ...] = field(default_factory=tuple)

    @property
    def bits_per_s(self) -> float:
        return sum(t.bits_per_s for t in self.traffic)

    @property
    def load(self) -> float:
        """Fraction of the bus time [0..1] (can exceed 1: the configuration cannot run)."""
        return self.bits_per_s / self.bitrate

    def describe(self) -> str:
        """One line per traffic item: frames, bits and share of the bus."""
        parts = [f'{t.name}: {t.count} x {t.n_bytes} B every {1e3 * t.period_s:g} ms = '
                 f'{100 * t.bits_per_s / self.bitrate:.1f} %' for t in self.traffic]
        return '; '.join(parts) + f' (at {self.bitrate / 1e3:g} kbit/s)'


def cyclic_bus_load(*, bitrate: int, n_drives: int, sync_period_s: float, rpdo_bytes: int,
                    tpdo_bytes: tuple[int, ...], tpdo_dividers: tuple[int, ...], heartbeat_period_s: float,
                    sync_bytes: int = 0) -> BusLoad:
    """Bus load of SYNC + one RPDO per drive per cycle + TPDOs every ``divider``-th SYNC + heartbeats.

    Args:
        bitrate: CAN bit rate [bit/s].
        n_drives: number of drives on the bus.
        sync_period_s: SYNC period [s].
        rpdo_bytes: data bytes of the per-cycle RPDO.
        tpdo_bytes, tpdo_dividers: data bytes and SYNC divider (transmission type) of each TPDO.
        heartbeat_period_s: heartbeat period of every drive and of the master [s] (1-byte frames).
        sync_bytes: 0, or 1 with the SYNC counter.
    """
    if not (sync_period_s > 0 and math.isfinite(sync_period_s)):
        msg = f'sync_period_s must be > 0, got {sync_period_s}'
        raise ValueError(msg)
    items = [Traffic('SYNC', sync_bytes, 1, sync_period_s),
             Traffic('RPDO1', rpdo_bytes, n_drives, sync_period_s)]
    for k, (nb, div) in enumerate(zip(tpdo_bytes, tpdo_dividers, strict=True), start=1):
        items.append(Traffic(f'TPDO{k}', nb, n_drives, sync_period_s * div))
    items.append(Traffic('heartbeat', 1, n_drives + 1, heartbeat_period_s))
    return BusLoad(int(bitrate), tuple(items))
