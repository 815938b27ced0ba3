"""A mission's verdicts and its radio report line, checked against hand-worked values."""

from __future__ import annotations

import pytest

from core.mission import NO_FRAME, ViewpointValue, judge


def _vv(cell, vwc, reason=None) -> ViewpointValue:
    return ViewpointValue(cell, vwc, None if vwc is None else 105.0, 0.9, True, reason)


def test_verdicts() -> None:
    dry = [_vv((1, 1), 12.0), _vv((1, 2), 14.0), _vv((1, 3), 16.0)]
    r = judge(3, "S2", dry, threshold_pct=20.0, sensor_vwc_pct=15.3, time_s=10.0)
    assert r.verdict == "confirmed" and r.reason is None
    assert (r.mean_vwc_pct, r.min_vwc_pct, r.max_vwc_pct) == pytest.approx((14.0, 12.0, 16.0))
    assert r.sensor_vwc_pct == 15.3 and r.mission == 3 and r.subfield == "S2"
    wet = [_vv((1, 1), 12.0), _vv((1, 2), 30.0), _vv((1, 3), 33.0)]
    assert judge(3, "S2", wet, threshold_pct=20.0, sensor_vwc_pct=15.0, time_s=1).verdict == (
        "false-alarm"
    )
    # Exactly at the threshold is not under it.
    at = [_vv((1, 1), 20.0)]
    assert judge(1, "S1", at, threshold_pct=20.0, sensor_vwc_pct=None, time_s=1).verdict == (
        "false-alarm"
    )
    failed = [_vv((1, 1), 12.0), _vv((1, 2), None, NO_FRAME)]
    r = judge(1, "S1", failed, threshold_pct=20.0, sensor_vwc_pct=None, time_s=1)
    assert r.verdict == "incomplete" and "no frame" in (r.reason or "")
    assert r.mean_vwc_pct == pytest.approx(12.0)
    unusable = [_vv((1, 1), None, "too little soil"), _vv((1, 2), 25.0)]
    r = judge(1, "S1", unusable, threshold_pct=20.0, sensor_vwc_pct=None, time_s=1)
    assert r.verdict == "false-alarm"  # one unusable frame is skipped, not a failure
    nothing = [_vv((1, 1), None, "too little soil")]
    r = judge(1, "S1", nothing, threshold_pct=20.0, sensor_vwc_pct=None, time_s=1)
    assert r.verdict == "incomplete" and "too little soil" in (r.reason or "")
    r = judge(
        1, "S1", dry, threshold_pct=20.0, sensor_vwc_pct=None, time_s=1, cut_short="low battery"
    )
    assert r.verdict == "incomplete" and r.reason == "low battery"


def test_report_payload_is_one_short_parseable_line() -> None:
    from core.mission import MAX_REPORT_BYTES, report_payload

    r = judge(
        3,
        "S2",
        [_vv((1, 1), 12.0), _vv((1, 2), 16.1), _vv((1, 3), 14.5)],
        threshold_pct=20.0,
        sensor_vwc_pct=15.3,
        time_s=1,
    )
    assert report_payload(r) == b"FW1 3 S2 confirmed 14.2 12.0 16.1 15.3"
    empty = judge(4, "S5", [], threshold_pct=20.0, sensor_vwc_pct=None, time_s=1)
    assert report_payload(empty) == b"FW1 4 S5 incomplete - - - -"
    long_id = judge(
        5, "Ä" * 200, [_vv((1, 1), 30.0)], threshold_pct=20.0, sensor_vwc_pct=1.0, time_s=1
    )
    payload = report_payload(long_id)
    assert len(payload) <= MAX_REPORT_BYTES and payload.isascii()
    assert payload.split()[-5:] == [b"false-alarm", b"30.0", b"30.0", b"30.0", b"1.0"]
