"""The trend rule: time-bounded points, capped length, no None values."""

from collections import deque

from core.trend import add_point


def test_a_point_within_the_step_of_the_last_is_not_kept() -> None:
    t: deque[tuple[float, float]] = deque()
    assert add_point(t, 0.0, 20.0, step_s=60.0)
    assert not add_point(t, 59.9, 21.0, step_s=60.0)
    assert add_point(t, 60.0, 22.0, step_s=60.0)
    assert list(t) == [(0.0, 20.0), (60.0, 22.0)]


def test_unknown_values_never_enter_the_trend() -> None:
    t: deque[tuple[float, float]] = deque()
    assert not add_point(t, 0.0, None)
    assert not t


def test_the_trend_keeps_only_the_newest_points() -> None:
    t: deque[tuple[float, float]] = deque()
    for i in range(10):
        add_point(t, i * 60.0, float(i), step_s=60.0, max_points=4)
    assert [v for _, v in t] == [6.0, 7.0, 8.0, 9.0]
