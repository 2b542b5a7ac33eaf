"""Units of simulated time: integer nanoseconds (MCAP's log_time), and the conversions.

Every time that travels or is recorded is an int of ns; configuration speaks seconds
and milliseconds. These are the only conversions between them.
"""

from __future__ import annotations

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000


def s_to_ns(seconds: float) -> int:
    """Seconds as whole nanoseconds (rounded to the nearest)."""
    return round(seconds * NS_PER_S)


def ms_to_ns(milliseconds: float) -> int:
    """Milliseconds as whole nanoseconds (rounded to the nearest)."""
    return round(milliseconds * NS_PER_MS)


def ns_to_s(nanoseconds: int) -> float:
    return nanoseconds / NS_PER_S
