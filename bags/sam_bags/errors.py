"""Exceptions of sam_bags: one root, subclasses carry the offending values."""

from __future__ import annotations

from pathlib import Path


class BagError(Exception):
    """Root of every error raised by sam_bags (the CLIs print it as one ``ERROR:`` line)."""


class BagFormatError(BagError):
    """A bag directory or MCAP file is missing, malformed or not a rosbag2 MCAP bag."""


class BagNotClosedError(BagFormatError):
    """An MCAP file has no summary/footer: the recorder was killed before closing it."""

    def __init__(self, path: Path, detail: str = '') -> None:
        self.path = Path(path)
        extra = f' ({detail})' if detail else ''
        super().__init__(f'{self.path} was not closed{extra}: the recorder was probably killed; '
                         f'run `sam-record --recover {self.path.parent if self.path.suffix else self.path}` first')


class TopicNotFoundError(BagError):
    """A topic asked for is not in the bag."""

    def __init__(self, topics: list[str], available: list[str]) -> None:
        self.topics, self.available = list(topics), list(available)
        super().__init__(f'topic(s) {", ".join(self.topics)} not in the bag (it has: '
                         f'{", ".join(self.available) or "no topics"})')


class UnknownTypeError(BagError):
    """A message type has no definition (or no installed Python class, where one is needed)."""

    def __init__(self, msgtype: str, why: str) -> None:
        self.msgtype = msgtype
        super().__init__(f'message type {msgtype}: {why}')


class LayoutError(BagError):
    """Messages of a topic do not share one CDR layout (the vectorised decoder cannot be used)."""
