"""The rosbag2 MCAP bag layout shared by the writer, the reader and the recovery: the MCAP
constants, the footer check, ``metadata.yaml`` and the recorder's loss record in it.

Layout (what ``ros2 bag record -s mcap`` writes in Jazzy, metadata version 9)::

    my_bag/
      metadata.yaml        rosbag2_bagfile_information, storage_identifier 'mcap'
      my_bag_0.mcap        profile 'ros2'; schemas 'ros2msg' with full dependency text;
      my_bag_1.mcap        channels 'cdr' with metadata offered_qos_profiles + topic_type_hash
"""

from __future__ import annotations

import os
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, NamedTuple

import yaml

from .errors import BagFormatError, BagNotClosedError
from .qos import QosDict

MAGIC = b'\x89MCAP0\r\n'
FOOTER_RECORD_SIZE = 1 + 8 + 8 + 8 + 4
#: Opcode + length + channel id + sequence + log time + publish time before a message's data.
MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8
#: rosbag2_storage_mcap's default chunk size (McapWriterOptions.chunkSize).
DEFAULT_CHUNK_SIZE = 768 * 1024
DEFAULT_CHUNK_INTERVAL_S = 1.0
COMPRESSIONS = ('none', 'zstd', 'lz4')
ROS_DISTRO = 'jazzy'
METADATA_VERSION = 9

try:
    _VERSION = version('sam_bags')
except PackageNotFoundError:  # running from a source checkout
    _VERSION = '0.1.0'


def _topic_metadata(name: str, msgtype: str, fmt: str, qos: list[QosDict], type_hash: str) -> dict[str, Any]:
    return {'name': name, 'type': msgtype, 'serialization_format': fmt,
            'offered_qos_profiles': list(qos), 'type_description_hash': type_hash}


def build_metadata(files: list[tuple[str, int, int, int]], topics: list[tuple[dict[str, Any], int]], *,
                   custom_data: dict[str, str] | None = None) -> dict[str, Any]:
    """``metadata.yaml`` content (rosbag2 version 9).

    Args:
        files: (relative path, message count, start [ns], end [ns]) per MCAP file.
        topics: (topic_metadata dict, message count) per topic.
    """
    counted = [f for f in files if f[1] > 0]
    start = min((f[2] for f in counted), default=0)
    end = max((f[3] for f in counted), default=0)
    return {'rosbag2_bagfile_information': {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': max(0, end - start)},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f[1] for f in files),
        'topics_with_message_count': [{'topic_metadata': tm, 'message_count': n} for tm, n in topics],
        # MCAP chunk compression is internal to the storage: rosbag2 leaves these empty.
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f[0] for f in files],
        'files': [{'path': f[0], 'starting_time': {'nanoseconds_since_epoch': f[2] if f[1] else 0},
                   'duration': {'nanoseconds': max(0, f[3] - f[2]) if f[1] else 0}, 'message_count': f[1]}
                  for f in files],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ROS_DISTRO,
    }}


def write_metadata(bag_dir: Path, metadata: dict[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temp file + rename)."""
    path = Path(bag_dir) / 'metadata.yaml'
    tmp = path.with_suffix('.yaml.tmp')
    tmp.write_text(yaml.safe_dump(metadata, sort_keys=False, default_flow_style=False))
    os.replace(tmp, path)
    return path


#: ``metadata.yaml`` custom data key of the recorder's loss counts (a JSON object per topic).
LOSSES_KEY = 'losses'


class TopicLoss(NamedTuple):
    """Messages of one topic the recorder knows it did not receive.

    ``lost`` counts the gaps in the publishers' sequence numbers (a middleware queue that
    overflowed, a sample DDS dropped); it is exact while the topic has one publisher, and
    ``counted`` is False for a topic on which several publishers were seen (their numbers
    interleave), where ``lost`` is 0 and only ``dds_lost`` (DDS's own message-lost count)
    is known.
    """

    lost: int
    dds_lost: int = 0
    counted: bool = True

    @property
    def total(self) -> int:
        """The messages lost: the sequence gaps (DDS's count is part of them) where counted."""
        return max(self.lost, self.dds_lost) if self.counted else self.dds_lost

    @property
    def any(self) -> bool:
        return self.total > 0


def format_losses(losses: dict[str, TopicLoss]) -> str:
    """The custom-data string of :data:`LOSSES_KEY` (JSON, topics sorted)."""
    import json

    return json.dumps({t: {'lost': v.lost, 'dds_lost': v.dds_lost, 'counted': v.counted}
                       for t, v in sorted(losses.items())}, separators=(',', ':'))


def parse_losses(text: str | None) -> dict[str, TopicLoss]:
    """:func:`format_losses` back; an absent or unreadable record is no record (empty)."""
    import json

    if not text:
        return {}
    try:
        raw = json.loads(text)
        return {str(t): TopicLoss(int(v['lost']), int(v.get('dds_lost', 0)), bool(v.get('counted', True)))
                for t, v in raw.items()}
    except (ValueError, TypeError, KeyError, AttributeError):
        return {}


def _read_footer(path: Path) -> None:
    """Raise BagNotClosedError unless the file ends with a footer record and the magic."""
    size = path.stat().st_size
    with path.open('rb') as f:
        head = f.read(8)
        if head != MAGIC:
            msg = f'{path} is not an MCAP file (bad magic {head!r})'
            raise BagFormatError(msg)
        if size < 8 + FOOTER_RECORD_SIZE + 8:
            raise BagNotClosedError(path, f'only {size} bytes')
        f.seek(size - 8 - FOOTER_RECORD_SIZE)
        tail = f.read()
    if tail[-8:] != MAGIC or tail[0] != 0x02:
        raise BagNotClosedError(path, 'no footer')


def _mcap_files(path: Path) -> list[Path]:
    files = sorted(path.glob('*.mcap'), key=lambda p: (len(p.stem), p.stem))
    return files
