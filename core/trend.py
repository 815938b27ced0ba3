"""The per-subfield moisture trend: one rule, kept by the engine and redrawn by the console.

A reading at least `step_s` after the trend's last point becomes a new point; the others are
not kept, so the trend is bounded by time, not by the sensors' rate. The trend holds at most
`max_points` points (4 h at the default step). A console attached later applies the same rule
to the snapshot's history and the readings that follow, so it draws what the engine keeps.
"""

from __future__ import annotations

from collections import deque

TREND_STEP_S = 60.0
TREND_POINTS = 240

Trend = deque[tuple[float, float]]


def add_point(
    trend: Trend,
    time_s: float,
    vwc_pct: float | None,
    step_s: float = TREND_STEP_S,
    max_points: int = TREND_POINTS,
) -> bool:
    """Add a reading to `trend` if the rule keeps it; True when it was kept."""
    if vwc_pct is None or (trend and time_s - trend[-1][0] < step_s):
        return False
    trend.append((time_s, vwc_pct))
    while len(trend) > max_points:
        trend.popleft()
    return True
