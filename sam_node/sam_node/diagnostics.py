"""A node's one-status ``/diagnostics`` message, with the sent counts of its topics."""

from __future__ import annotations

from typing import Any


def diagnostic(node: Any, level: bytes, message: str, values: dict[str, Any]) -> Any:
    """A one-status ``DiagnosticArray`` of ``node`` (named after it), with its sent counts."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from .sent import sent_values

    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    st = DiagnosticStatus(level=level, name=f'{node.get_name()}', message=message,
                          hardware_id=node.get_fully_qualified_name())
    st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()] + sent_values(node)
    arr.status = [st]
    return arr
