"""The localizer node's /diagnostics message: one DiagnosticStatus built from the statistics
window (ros/stats.py), the lifecycle state, the last failure and the gate's counters."""
from __future__ import annotations

import os
from typing import Any, Iterable, Mapping, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .stats import ERROR, OK, WARN, WindowReport

LEVELS = {OK: DiagnosticStatus.OK, WARN: DiagnosticStatus.WARN, ERROR: DiagnosticStatus.ERROR}


def diagnostic_array(*, node_name: str, map_path: str, state: str, failure: str,
                     window: WindowReport, gate_counts: Optional[Mapping[str, int]],
                     stamp: Any, extra: Iterable[tuple[str, str]] = ()) -> DiagnosticArray:
    """Active: the window's level and message. In any other state the message is the state,
    at WARN, or, with `failure` (the line of the transition that failed, e.g. "configure
    failed: ..."), the state and that line at ERROR. The status is named after the node
    ("<namespace>/<name>: localization"), its hardware_id is the map's file (or site folder's)
    name; `stamp` is the header's builtin_interfaces/Time; `extra` key / value pairs come last
    (a site's active cell and cell loads)."""
    level, message = window.level, window.message
    if state != "active":
        level = ERROR if failure else WARN
        message = f"{state}: {failure}" if failure else state
    values = [("lifecycle_state", state), *window.values]
    if gate_counts is not None:
        values += [(f"gate_{k}", str(v)) for k, v in gate_counts.items()]
    values += list(extra)
    name = os.path.basename(os.path.normpath(map_path)) if map_path else ""
    status = DiagnosticStatus(level=LEVELS[level], name=f"{node_name.lstrip('/')}: localization",
                              message=message, hardware_id=name)
    status.values = [KeyValue(key=k, value=v) for k, v in values]
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = [status]
    return arr
