"""Sensor conversion (ADC -> volts -> divider -> VWC) and the alarm policy state machine."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from core.errors import InputError
from core.sensors import (
    Adc,
    AlarmChange,
    AlarmPolicy,
    AlarmTracker,
    SensorSample,
    SensorSpec,
    adc_full_scale,
    adc_to_volts,
    convert,
    counts_to_volts,
    find_spec,
    sensor_volts,
    vwc_from_volts,
)

SPEC = SensorSpec(subfield="S1", node="0013A20040522BAA")


# --- conversion -------------------------------------------------------------------------


def test_adc_to_volts_follows_digis_formula() -> None:
    # Digi: AD(mV) = reading * 1200 mV / 1023 on a 10-bit, 1.2 V XBee S2C.
    assert adc_to_volts(0, SPEC) == 0.0
    assert adc_to_volts(1023, SPEC) == pytest.approx(1.2)
    assert adc_to_volts(0x0225, SPEC) == pytest.approx(549 * 1.2 / 1023)
    xbee3 = SensorSpec(subfield="S1", node="n", adc_bits=12, vref_v=2.5)
    assert adc_to_volts(4095, xbee3) == pytest.approx(2.5)
    assert adc_to_volts(2048, xbee3) == pytest.approx(2048 * 2.5 / 4095)


@given(
    bits=st.integers(min_value=8, max_value=16),
    vref=st.floats(min_value=0.5, max_value=5.0),
    data=st.data(),
)
def test_one_conversion_of_counts_for_every_adc(
    bits: int, vref: float, data: st.DataObject
) -> None:
    # Digi's formula, written out here, against each way counts become volts in core.
    raw = data.draw(st.integers(min_value=0, max_value=(1 << bits) - 1))
    spec = SensorSpec(subfield="S1", node="n", adc_bits=bits, vref_v=vref)
    expected = raw * vref / (2**bits - 1)
    assert adc_full_scale(spec) == adc_full_scale(Adc(bits, vref)) == 2**bits - 1
    assert counts_to_volts(raw, spec) == counts_to_volts(raw, Adc(bits, vref))
    assert counts_to_volts(raw, spec) == pytest.approx(expected, rel=1e-12)
    assert adc_to_volts(raw, spec) == counts_to_volts(raw, spec)
    assert convert(SensorSample("n", "AD1", raw, -1.0, 0.0), spec).pin_v == adc_to_volts(raw, spec)


@pytest.mark.parametrize("raw", [-1, 1024])
def test_adc_out_of_range_is_refused(raw: int) -> None:
    with pytest.raises(InputError, match=r"outside 0\.\.1023"):
        adc_to_volts(raw, SPEC)


def test_divider_is_undone() -> None:
    # The default divider maps the 5 V sensor onto the 1.2 V pin.
    assert sensor_volts(1.2, SPEC) == pytest.approx(5.0)
    assert sensor_volts(0.6, SensorSpec(subfield="S", node="n", divider=2.0)) == 1.2


def test_two_point_curve() -> None:
    # dry 4.2 V = 0 %, wet 1.5 V = 50 %: the midpoint 2.85 V is 25 %.
    assert vwc_from_volts(4.2, SPEC) == pytest.approx(0.0)
    assert vwc_from_volts(1.5, SPEC) == pytest.approx(50.0)
    assert vwc_from_volts(2.85, SPEC) == pytest.approx(25.0)
    assert vwc_from_volts(4.8, SPEC) == 0.0  # drier than the dry point: clamped
    wet80 = SensorSpec(subfield="S", node="n", wet_pct=80.0)
    assert vwc_from_volts(0.2, wet80) == 100.0  # (4.0 / 2.7) * 80 = 118.5 -> clamped


def test_table_curve_interpolates_and_holds_at_the_ends() -> None:
    spec = SensorSpec(subfield="S", node="n", table=((4.0, 0.0), (1.0, 60.0), (2.0, 40.0)))
    assert vwc_from_volts(3.0, spec) == pytest.approx(20.0)
    assert vwc_from_volts(1.5, spec) == pytest.approx(50.0)
    assert vwc_from_volts(0.5, spec) == 60.0
    assert vwc_from_volts(4.5, spec) == 0.0


def test_degenerate_two_point_curve_is_an_input_error() -> None:
    with pytest.raises(InputError, match="dry_v and wet_v"):
        vwc_from_volts(2.0, SensorSpec(subfield="S", node="n", dry_v=2.0, wet_v=2.0))


def test_convert_from_counts_uses_the_specs_adc() -> None:
    # 512 counts of 1.2 V/10 bit = 0.6006 V at the pin, x 5/1.2 = 2.5024 V from the sensor.
    sample = SensorSample("0013A20040522BAA", "AD1", 512, 99.0, 10.0, supply_v=3.3, rssi_dbm=-60)
    r = convert(sample, SPEC)
    pin = 512 * 1.2 / 1023
    assert r.pin_v == pytest.approx(pin)
    assert r.sensor_v == pytest.approx(pin * 5.0 / 1.2)
    assert r.vwc_pct == pytest.approx((4.2 - pin * 5 / 1.2) / (4.2 - 1.5) * 50.0)
    assert (r.state, r.subfield, r.time_s, r.supply_v, r.rssi_dbm) == ("ok", "S1", 10.0, 3.3, -60)


def test_a_reading_carries_its_specs_sd_and_a_fault_none() -> None:
    assert SensorSpec(subfield="S", node="n").sigma_pct == 2.0
    spec = SensorSpec(subfield="S1", node="n", sigma_pct=3.5)
    ok = convert(SensorSample("n", "AD1", None, 0.48, 1.0), spec)
    assert ok.state == "ok" and ok.sd_pct == 3.5
    fault = convert(SensorSample("n", "AD1", None, 0.0, 1.0), spec)
    assert fault.state == "fault" and fault.sd_pct is None


def test_convert_from_volts_when_no_counts() -> None:
    r = convert(SensorSample("S1", "AD1", None, 0.48, 1.0), SPEC)
    assert r.pin_v == 0.48 and r.sensor_v == pytest.approx(2.0)


@pytest.mark.parametrize("pin_v", [0.0, 0.04, 1.19])  # unplugged, open, shorted to the rail
def test_implausible_volts_are_a_fault_without_moisture(pin_v: float) -> None:
    # 0.04 V x 5/1.2 = 0.17 V < 0.2 V; 1.19 V x 5/1.2 = 4.96 V > 4.9 V.
    r = convert(SensorSample("S1", "AD1", None, pin_v, 1.0), SPEC)
    assert r.state == "fault" and r.vwc_pct is None


def test_counts_beyond_the_specs_adc_are_a_fault_not_an_exception() -> None:
    # An 8-bit spec receiving 10-bit counts: a configuration mistake, shown as a fault.
    spec = SensorSpec(subfield="S1", node="n", adc_bits=8, vref_v=1.2)
    r = convert(SensorSample("n", "AD1", 300, 0.0, 1.0), spec)
    assert r.state == "fault" and r.vwc_pct is None
    assert r.pin_v == pytest.approx(300 * 1.2 / 255)


def test_find_spec_by_address_or_name_and_channel() -> None:
    specs = (SPEC, SensorSpec(subfield="S2", node="north-bed", channel="AD2"))
    assert find_spec(SensorSample("0013a20040522baa", "AD1", 1, 0.0, 0.0), specs) is SPEC
    assert find_spec(SensorSample("NORTH-BED", "AD2", 1, 0.0, 0.0), specs) is specs[1]
    assert find_spec(SensorSample("north-bed", "AD1", 1, 0.0, 0.0), specs) is None
    # In API mode samples carry addresses; the names the feed learnt map them to NI.
    by_addr = SensorSample("0013A2004052C0DE", "AD2", 1, 0.0, 0.0)
    assert find_spec(by_addr, specs) is None
    assert find_spec(by_addr, specs, {"0013A2004052C0DE": "North-Bed"}) is specs[1]


# --- alarm policy -----------------------------------------------------------------------

POLICY = AlarmPolicy(threshold_pct=20.0, hysteresis_pct=3.0, debounce=3, max_age_s=120.0)


def feed(tracker: AlarmTracker, values: list[float | None], t0: float = 0.0) -> list[str]:
    states = []
    for k, v in enumerate(values):
        tracker.update(v, 2.5, t0 + k)
        states.append(tracker.state)
    return states


def test_starts_unknown_and_goes_ok() -> None:
    tracker = AlarmTracker(POLICY, subfield="S1")
    assert tracker.state == "unknown" and tracker.check(1e9) is None
    change = tracker.update(30.0, 2.5, 5.0)
    assert change == AlarmChange("S1", "unknown", "ok", 5.0, 30.0)
    assert tracker.update(31.0, 2.5, 6.0) is None  # no change, no event


def test_dry_only_after_debounce_consecutive_readings() -> None:
    tracker = AlarmTracker(POLICY)
    assert feed(tracker, [25.0, 19.0, 19.5, 21.0, 19.0, 18.0]) == ["ok"] * 6
    change = tracker.update(17.0, 2.5, 10.0)
    assert change is not None and (change.previous, change.state, change.vwc_pct) == (
        "ok",
        "dry",
        17.0,
    )


def test_cleared_only_above_threshold_plus_hysteresis() -> None:
    tracker = AlarmTracker(POLICY)
    feed(tracker, [10.0, 10.0, 10.0])
    assert tracker.state == "dry"
    assert feed(tracker, [21.0, 23.0, 20.0, 22.9], t0=3) == ["dry"] * 4
    assert feed(tracker, [23.1], t0=7) == ["ok"]
    # Back to ok, dryness must be debounced again.
    assert feed(tracker, [19.0, 19.0], t0=8) == ["ok", "ok"]


def test_stale_after_max_age_and_value_not_kept() -> None:
    tracker = AlarmTracker(POLICY, subfield="S3")
    tracker.update(30.0, 2.5, 100.0)
    assert tracker.check(220.0) is None  # exactly max_age: still fresh
    change = tracker.check(220.5)
    assert change == AlarmChange("S3", "ok", "stale", 220.5, None)
    assert tracker.vwc_pct is None and tracker.age_s(220.5) == pytest.approx(120.5)
    assert tracker.check(500.0) is None  # stale once, not again
    assert tracker.update(30.0, 2.5, 501.0) is not None and tracker.state == "ok"


def test_fault_is_never_dry() -> None:
    tracker = AlarmTracker(POLICY)
    assert feed(tracker, [None] * 5) == ["fault"] * 5
    # Plausibility from the spec: valid-looking VWC, impossible volts.
    tracker = AlarmTracker.for_spec(POLICY, SPEC)
    for k in range(5):
        tracker.update(5.0, 4.95, float(k))
        assert tracker.state == "fault"
    assert tracker.vwc_pct is None


def test_fault_breaks_the_debounce_count() -> None:
    tracker = AlarmTracker(POLICY)
    assert feed(tracker, [19.0, 19.0, None, 19.0, 19.0]) == ["ok", "ok", "fault", "ok", "ok"]
    assert feed(tracker, [19.0], t0=5) == ["dry"]


def test_dry_survives_a_fault_or_stale_spell_until_really_wet() -> None:
    tracker = AlarmTracker(POLICY)
    feed(tracker, [10.0, 10.0, 10.0])
    assert feed(tracker, [None, 22.0], t0=3) == ["fault", "dry"]
    tracker.check(1000.0)
    assert tracker.state == "stale"
    assert feed(tracker, [23.5], t0=1001) == ["ok"]


def test_health_is_kept() -> None:
    tracker = AlarmTracker(POLICY)
    tracker.update(30.0, 2.5, 1.0, supply_v=3.29, rssi_dbm=-71.0)
    tracker.update(30.0, 2.5, 2.0, supply_v=3.21)
    assert (tracker.health.supply_v, tracker.health.rssi_dbm, tracker.health.time_s) == (
        3.21,
        -71.0,
        2.0,
    )


def test_update_reading_takes_a_converted_reading() -> None:
    tracker = AlarmTracker.for_spec(POLICY, SPEC)
    reading = convert(SensorSample("S1", "AD1", None, 0.0, 3.0), SPEC)
    assert tracker.update_reading(reading) == AlarmChange("S1", "unknown", "fault", 3.0, None)


def test_debounce_below_one_is_refused() -> None:
    with pytest.raises(InputError, match="debounce"):
        AlarmTracker(AlarmPolicy(debounce=0))


readings = st.lists(
    st.one_of(st.none(), st.floats(0.0, 40.0, allow_nan=False)), min_size=1, max_size=40
)


@given(readings, st.integers(1, 4))
def test_alarm_invariants(values: list[float | None], debounce: int) -> None:
    policy = AlarmPolicy(threshold_pct=20.0, hysteresis_pct=3.0, debounce=debounce)
    tracker = AlarmTracker(policy)
    for k, v in enumerate(values):
        tracker.update(v, 2.5, float(k))
        recent = values[max(0, k - debounce + 1) : k + 1]
        if v is None:
            assert tracker.state == "fault"
        elif v > 23.0:
            assert tracker.state == "ok"
        elif len(recent) == debounce and all(r is not None and r < 20.0 for r in recent):
            assert tracker.state == "dry"
        else:
            assert tracker.state in ("ok", "dry")
        if tracker.state == "dry":
            # Dry needs `debounce` readings under the threshold at some point before.
            assert any(
                all(r is not None and r < 20.0 for r in values[j - debounce + 1 : j + 1])
                for j in range(debounce - 1, k + 1)
            )
