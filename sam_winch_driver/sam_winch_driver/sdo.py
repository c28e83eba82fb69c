"""SDO access for drive configuration: retries on silence, errors that name node and object.

An SDO abort is the drive's definite answer (wrong object, value out of range, wrong state), so
it is not retried; a missing answer (bus glitch, drive busy) is retried ``RETRIES`` times.
"""

from __future__ import annotations

import logging
import time

from canopen import RemoteNode
from canopen.sdo.base import SdoVariable
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from .errors import (
    DriveNotRespondingError,
    SdoConfigError,
    VerificationError,
    abort_meaning,
)

logger = logging.getLogger(__name__)


class SdoConfigurator:
    """Reads and writes objects of one drive by expedited SDO (through ``node.sdo``).

    Class constants are the tunables; tests override them on the class or an instance.
    """

    RESPONSE_TIMEOUT: float = 0.3  #: per SDO request [s] (canopen's SdoClient default)
    RETRIES: int = 2  #: extra attempts after a request got no answer
    VERIFY_TIMEOUT: float = 0.5  #: how long a read-back may take to show the written value [s]
    VERIFY_INTERVAL: float = 0.01  #: between read-back attempts [s]

    def __init__(self, node: RemoteNode) -> None:
        self.node = node
        node.sdo.RESPONSE_TIMEOUT = self.RESPONSE_TIMEOUT
        # canopen's MAX_RETRIES counts attempts (1 = a single try; 0 would loop forever): we
        # retry ourselves so that every attempt is logged and the final error names the object.
        node.sdo.MAX_RETRIES = 1

    def _name(self, index: int, subindex: int) -> str:
        var = self.node.object_dictionary.get_variable(index, subindex)
        return var.name if var is not None else '(not in object dictionary)'

    def _call(self, action: str, index: int, subindex: int, fn):  # type: ignore[no-untyped-def]
        attempts = 1 + self.RETRIES
        for attempt in range(1, attempts + 1):
            try:
                return fn()
            except SdoAbortedError as exc:
                raise SdoConfigError(self.node.id, index, subindex, self._name(index, subindex), action,
                                     exc.code, abort_meaning(exc.code)) from exc
            except SdoCommunicationError as exc:
                logger.warning('node %d: SDO %s of 0x%04X:%02X got no answer (attempt %d/%d): %s',
                               self.node.id, action, index, subindex, attempt, attempts, exc)
                last = exc
        what = (f'no SDO response to the {action} of 0x{index:04X}:{subindex:02X} '
                f'{self._name(index, subindex)} after {attempts} attempts of {self.RESPONSE_TIMEOUT} s')
        raise DriveNotRespondingError(self.node.id, what, index=index, subindex=subindex,
                                      name=self._name(index, subindex), action=action) from last

    def _var(self, index: int, subindex: int):  # type: ignore[no-untyped-def]
        """The canopen SdoVariable of index:subindex; KeyError if the OD lacks it."""
        if self.node.object_dictionary.get_variable(index, subindex) is None:
            raise KeyError((index, subindex))
        obj = self.node.sdo[index]
        return obj if isinstance(obj, SdoVariable) else obj[subindex]

    def read(self, index: int, subindex: int = 0) -> int:
        """Read an integer object; raises SdoConfigError / DriveNotRespondingError."""
        try:
            var = self._var(index, subindex)
        except KeyError as exc:
            raise SdoConfigError(self.node.id, index, subindex, '(not in object dictionary)', 'upload',
                                 None, 'object not in the master object dictionary') from exc
        return int(self._call('upload', index, subindex, lambda: var.raw))

    def write(self, index: int, subindex: int, value: int) -> None:
        """Write an integer object (expedited download)."""
        try:
            var = self._var(index, subindex)
        except KeyError as exc:
            raise SdoConfigError(self.node.id, index, subindex, '(not in object dictionary)', 'download',
                                 None, 'object not in the master object dictionary') from exc

        def _set() -> None:
            var.raw = value

        logger.debug('node %d: 0x%04X:%02X := %d', self.node.id, index, subindex, value)
        self._call('download', index, subindex, _set)

    def write_verified(self, index: int, subindex: int, value: int, *, read_index: int | None = None,
                       read_subindex: int = 0) -> None:
        """Write, then read back (from ``read_index`` if given, e.g. 0x6061 for 0x6060) until equal."""
        self.write(index, subindex, value)
        ri = index if read_index is None else read_index
        rs = subindex if read_index is None else read_subindex
        deadline = time.monotonic() + self.VERIFY_TIMEOUT
        while True:
            actual = self.read(ri, rs)
            if actual == value:
                return
            if time.monotonic() > deadline:
                raise VerificationError(self.node.id, ri, rs, self._name(ri, rs), value, actual)
            time.sleep(self.VERIFY_INTERVAL)
