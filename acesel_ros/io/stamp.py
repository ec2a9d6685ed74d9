"""builtin_interfaces/Time fields (`sec`, `nanosec`) -> integer nanoseconds or seconds."""
from __future__ import annotations


def stamp_to_ns(stamp) -> int:
    """Integer nanoseconds (exact, for matching stamps; 0 when unset)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamp_to_sec(stamp) -> float:
    """Seconds as a float."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)
