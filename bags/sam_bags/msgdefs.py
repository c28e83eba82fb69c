"""Message definitions for the ``ros2msg`` schemas of a bag, the way rosbag2 writes them.

rosbag2 (``LocalMessageDefinitionSource``) embeds the ``.msg`` text of the type followed by the
text of every type it depends on, each introduced by a line of 80 ``=`` and ``MSG: pkg/Type``.
We read the installed ``share/<pkg>/msg/<Type>.msg`` files of every ament prefix (the venv is
one), so comments survive and Foxglove shows the same text as for a ``ros2 bag record`` bag.
The RIHS01 type hash comes from the ``.json`` type description rosidl installs next to the
``.msg`` (the hash rclpy itself uses), falling back to computing it with ``rosbags``.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import get_types_from_msg
from rosbags.typesys.store import Typestore

from .errors import UnknownTypeError

SEPARATOR = '=' * 80


@dataclass(frozen=True)
class MessageDefinition:
    """The full definition of one message type, ready for an MCAP schema record."""

    msgtype: str  #: 'pkg/msg/Type'
    text: str  #: concatenated ros2msg text (type first, then dependencies)
    type_hash: str  #: 'RIHS01_<hex>'
    encoding: str = 'ros2msg'


def normalize_type(msgtype: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type'."""
    parts = msgtype.split('/')
    if len(parts) == 2:
        return f'{parts[0]}/msg/{parts[1]}'
    if len(parts) == 3 and parts[1] == 'msg':
        return msgtype
    raise UnknownTypeError(msgtype, "not a message type name of the form 'pkg/msg/Type'")


def ament_prefixes() -> list[Path]:
    """Ament prefixes to search: ``AMENT_PREFIX_PATH`` then this interpreter's prefix (the venv)."""
    out: list[Path] = []
    for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if p and Path(p) not in out:
            out.append(Path(p))
    if Path(sys.prefix) not in out:
        out.append(Path(sys.prefix))
    return out


def find_msg_file(msgtype: str, prefixes: tuple[Path, ...] | None = None) -> Path:
    """Path of the installed ``.msg`` file of ``msgtype``; UnknownTypeError when none is installed."""
    pkg, _, name = normalize_type(msgtype).split('/')
    for prefix in prefixes or tuple(ament_prefixes()):
        f = prefix / 'share' / pkg / 'msg' / f'{name}.msg'
        if f.is_file():
            return f
    raise UnknownTypeError(msgtype, f'no installed definition (share/{pkg}/msg/{name}.msg) in any ament prefix '
                                    f'({os.pathsep.join(map(str, prefixes or ament_prefixes()))})')


def _dependencies(msgtype: str, text: str) -> list[str]:
    """Message types directly referenced by the fields of ``text``."""
    from rosbags.interfaces import Nodetype

    types = get_types_from_msg(text, msgtype)
    deps: list[str] = []

    def visit(desc: tuple) -> None:
        kind, arg = desc
        if kind == Nodetype.NAME:
            if arg not in deps:
                deps.append(arg)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            visit(arg[0])

    for _name, desc in types[msgtype][1]:
        visit(desc)
    return deps


def _json_hash(msg_file: Path) -> str | None:
    j = msg_file.with_suffix('.json')
    if not j.is_file():
        return None
    try:
        data = json.loads(j.read_text())
        for entry in data.get('type_hashes', []):
            if entry.get('type_name') == data['type_description_msg']['type_description']['type_name']:
                return str(entry['hash_string'])
    except (ValueError, KeyError, TypeError):
        return None
    return None


@lru_cache(maxsize=256)
def message_definition(msgtype: str) -> MessageDefinition:
    """Full ros2msg definition and RIHS01 hash of an installed message type.

    Raises:
        UnknownTypeError: the type or one of its dependencies has no installed ``.msg`` file.
    """
    top = normalize_type(msgtype)
    order: list[str] = []
    texts: dict[str, str] = {}
    stack = [top]
    while stack:  # depth-first, each type once, in first-seen order (like rosbag2)
        t = stack.pop(0)
        if t in texts:
            continue
        text = find_msg_file(t).read_text()
        texts[t] = text
        order.append(t)
        stack[:0] = [d for d in _dependencies(t, text) if d not in texts]
    parts = [texts[top].rstrip('\n') + '\n']
    for t in order[1:]:
        pkg, _, name = t.split('/')
        parts.append(f'{SEPARATOR}\nMSG: {pkg}/{name}\n{texts[t].rstrip(chr(10))}\n')
    full = ''.join(parts)
    type_hash = _json_hash(find_msg_file(top)) or typestore_from_definition(top, full).hash_rihs01(top)
    return MessageDefinition(top, full, type_hash)


def typestore_from_definition(msgtype: str, text: str, store: Typestore | None = None) -> Typestore:
    """A rosbags Typestore holding ``msgtype`` and its dependencies parsed from a schema text.

    This is how a reader without the package installed decodes messages: only the bag's
    embedded definition is used.
    """
    from rosbags.typesys import Stores, get_typestore

    ts = store if store is not None else get_typestore(Stores.EMPTY)
    ts.register(get_types_from_msg(text, normalize_type(msgtype)))
    return ts
