"""Sensor samples from the field network, their conversion to moisture and the alarm policy."""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from core.errors import InputError


@dataclass(frozen=True)
class SensorSample:
    """One analog reading from one sensor node, as decoded from the radio."""

    node: str
    """XBee 64-bit address as 16 upper-case hex digits, or the node identifier (NI)."""
    channel: str
    """Analog channel, `AD0`..`AD3`."""
    raw: int | None
    """ADC counts, when the node sent counts."""
    volts: float
    """Voltage at the XBee pin (before undoing the divider)."""
    time_s: float
    """Clock time of arrival, seconds."""
    supply_v: float | None = None
    rssi_dbm: float | None = None


@dataclass(frozen=True)
class SensorSpec:
    """How one sensor's pin voltage becomes moisture, and which subfield it watches."""

    subfield: str
    node: str
    """XBee 64-bit address (16 hex digits) or node identifier (NI)."""
    channel: str = "AD1"
    adc_bits: int = 10
    vref_v: float = 1.2
    """ADC reference: 1.2 V on XBee ZigBee S2/S2C; configurable for XBee 3 or an external VREF."""
    divider: float = 5.0 / 1.2
    """Factor undoing the resistor divider between the 5 V sensor and the XBee pin."""
    dry_v: float = 4.2
    """Sensor output (after undoing the divider) in dry soil (0 % VWC end of a two-point curve)."""
    wet_v: float = 1.5
    """Sensor output in saturated soil (`wet_pct` end of a two-point curve)."""
    wet_pct: float = 50.0
    table: tuple[tuple[float, float], ...] = ()
    """Optional (sensor volts, VWC %) points; when given, replaces the two-point curve."""
    min_plausible_v: float = 0.2
    max_plausible_v: float = 4.9
    """Sensor volts outside [min, max] mean unplugged or shorted: a fault, never 'dry'."""
    position_mm: tuple[float, float] | None = None
    """Where the sensor is buried, (x, y) in field mm; the map checks it lies in `subfield`."""
    name: str | None = None
    """A name for the sensor's subfield (`"north bed"`), shown beside its id."""
    sigma_pct: float = 2.0
    """One standard deviation of this sensor's VWC reading (% VWC): how far a reading may be
    from the soil's true VWC at the sensor (its calibration, its contact with the soil).
    Carried onto each reading as `sd_pct`, so a moisture map can weight it."""


@dataclass(frozen=True)
class AlarmPolicy:
    """When a subfield's sensor counts as dry, cleared, stale or faulty."""

    threshold_pct: float = 20.0
    hysteresis_pct: float = 3.0
    debounce: int = 3
    """Consecutive readings under the threshold before the alarm is raised."""
    max_age_s: float = 120.0
    """A reading older than this is stale: shown as missing, never as the last value."""


# --- conversion -------------------------------------------------------------------------


@dataclass(frozen=True)
class Adc:
    """An analog-to-digital converter: what its counts mean. `SensorSpec` is one too."""

    adc_bits: int = 10
    vref_v: float = 1.2
    """The XBee ZigBee S2/S2C's own: 10 bits, 1.2 V."""


def adc_full_scale(adc: Adc | SensorSpec) -> int:
    """The largest count the ADC gives: 2**bits - 1."""
    return (1 << adc.adc_bits) - 1


def counts_to_volts(raw: int, adc: Adc | SensorSpec) -> float:
    """ADC counts -> volts at the pin: raw / (2**bits - 1) * VREF (Digi's formula).

    The one conversion of counts: the feed (`hardware.sensor_feed`), `convert` and
    `adc_to_volts` all use it. No range check: see `adc_full_scale`.
    """
    return raw * adc.vref_v / adc_full_scale(adc)


def adc_to_volts(raw: int, spec: Adc | SensorSpec) -> float:
    """`counts_to_volts`, or `InputError` for counts the ADC cannot give."""
    full = adc_full_scale(spec)
    if not 0 <= raw <= full:
        raise InputError(f"ADC reading {raw} outside 0..{full} for a {spec.adc_bits}-bit ADC")
    return counts_to_volts(raw, spec)


def sensor_volts(pin_v: float, spec: SensorSpec) -> float:
    """Pin volts -> the sensor's own output volts, undoing the resistor divider."""
    return pin_v * spec.divider


def vwc_from_volts(v: float, spec: SensorSpec) -> float:
    """Sensor volts -> volumetric water content %, clamped to 0..100.

    With `spec.table` the points are interpolated linearly (held flat beyond the
    ends); otherwise the straight line through (dry_v, 0 %) and (wet_v, wet_pct).
    """
    if spec.table:
        points = sorted(spec.table)
        xs = [p[0] for p in points]
        ys = [p[1] for p in points]
        pct = _interp(v, xs, ys)
    else:
        if spec.dry_v == spec.wet_v:
            raise InputError(f"sensor {spec.subfield}: dry_v and wet_v are both {spec.dry_v} V")
        pct = (v - spec.dry_v) / (spec.wet_v - spec.dry_v) * spec.wet_pct
    return min(100.0, max(0.0, pct))


def _interp(x: float, xs: list[float], ys: list[float]) -> float:
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    k = bisect.bisect_right(xs, x)
    x0, x1, y0, y1 = xs[k - 1], xs[k], ys[k - 1], ys[k]
    return y0 if x1 == x0 else y0 + (y1 - y0) * (x - x0) / (x1 - x0)


def plausible(sensor_v: float, spec: SensorSpec) -> bool:
    """True when the sensor volts can come from a connected, working sensor."""
    return spec.min_plausible_v <= sensor_v <= spec.max_plausible_v


@dataclass(frozen=True)
class SensorReading:
    """A sample converted with its sensor's spec: volts, moisture and whether it is usable."""

    subfield: str
    node: str
    channel: str
    raw: int | None
    pin_v: float
    sensor_v: float
    vwc_pct: float | None
    """None when the reading is a fault (volts outside the plausible range)."""
    state: str
    """`ok`, or `fault` for an implausible (unplugged, shorted) sensor."""
    time_s: float
    supply_v: float | None = None
    rssi_dbm: float | None = None
    sd_pct: float | None = None
    """Standard deviation of `vwc_pct` (the spec's `sigma_pct`); None when there is no VWC."""


def convert(sample: SensorSample, spec: SensorSpec) -> SensorReading:
    """One sample -> its reading. Counts, when sent, are converted with the spec's ADC.

    Never raises on a sample: counts beyond the spec's ADC range (a wrong `adc_bits`, or
    a corrupt line) and implausible volts give a `fault` reading without moisture.
    """
    in_range = sample.raw is None or 0 <= sample.raw <= adc_full_scale(spec)
    pin_v = sample.volts if sample.raw is None else counts_to_volts(sample.raw, spec)
    v = sensor_volts(pin_v, spec)
    ok = in_range and plausible(v, spec)
    return SensorReading(
        subfield=spec.subfield,
        node=sample.node,
        channel=sample.channel,
        raw=sample.raw,
        pin_v=pin_v,
        sensor_v=v,
        vwc_pct=vwc_from_volts(v, spec) if ok else None,
        state="ok" if ok else "fault",
        time_s=sample.time_s,
        supply_v=sample.supply_v,
        rssi_dbm=sample.rssi_dbm,
        sd_pct=spec.sigma_pct if ok else None,
    )


def find_spec(
    sample: SensorSample,
    specs: Iterable[SensorSpec],
    names: Mapping[str, str] | None = None,
) -> SensorSpec | None:
    """The spec for a sample's node and channel.

    A spec's node matches the sample's node (address or name, any case) or, through
    `names` (address -> node identifier, as the feed learns them), the node's name.
    """
    return spec_for(sample.node, sample.channel, specs, names)


def spec_for(
    node_text: str,
    channel_text: str,
    specs: Iterable[SensorSpec],
    names: Mapping[str, str] | None = None,
) -> SensorSpec | None:
    """`find_spec` for a node and channel, before there is a sample (the feed's own use)."""
    node = node_text.upper()
    alias = (names or {}).get(node_text)
    keys = {node} if alias is None else {node, alias.upper()}
    channel = channel_text.upper()
    for spec in specs:
        if spec.node.upper() in keys and spec.channel.upper() == channel:
            return spec
    return None


# --- alarm policy -----------------------------------------------------------------------

STATES = ("unknown", "ok", "dry", "stale", "fault")


@dataclass(frozen=True)
class AlarmChange:
    """A subfield's alarm state changed."""

    subfield: str
    previous: str
    state: str
    time_s: float
    vwc_pct: float | None
    """The reading that caused it; None for stale and fault."""


@dataclass(frozen=True)
class Health:
    """The latest radio health figures seen from a sensor node."""

    supply_v: float | None = None
    rssi_dbm: float | None = None
    time_s: float | None = None


class AlarmTracker:
    """The alarm state of one subfield, driven by its readings; times are arguments.

    - dry: VWC under `threshold_pct` for `debounce` consecutive readings;
    - cleared (ok) only when VWC rises above `threshold_pct + hysteresis_pct`;
    - stale: `check(t)` finds no reading for more than `max_age_s`;
    - fault: the volts are implausible (`vwc_pct` None, or outside `plausible_v`),
      never dry. A subfield that was dry before a fault or stale spell goes back to
      dry, without a new debounce, if its next reading is not above the clear level.
    """

    def __init__(
        self,
        policy: AlarmPolicy,
        *,
        subfield: str = "",
        plausible_v: tuple[float, float] | None = None,
    ) -> None:
        if policy.debounce < 1:
            raise InputError(f"alarm debounce must be at least 1, got {policy.debounce}")
        self.policy = policy
        self.subfield = subfield
        self.plausible_v = plausible_v
        self.state = "unknown"
        """One of STATES."""
        self.vwc_pct: float | None = None
        """Latest usable VWC; None when stale, fault or unknown (never shown as current)."""
        self.last_time_s: float | None = None
        """When the latest reading, usable or not, arrived."""
        self.health = Health()
        self._under = 0
        self._was_dry = False

    @classmethod
    def for_spec(cls, policy: AlarmPolicy, spec: SensorSpec) -> AlarmTracker:
        return cls(
            policy,
            subfield=spec.subfield,
            plausible_v=(spec.min_plausible_v, spec.max_plausible_v),
        )

    def update(
        self,
        vwc_pct: float | None,
        sensor_v: float | None,
        time_s: float,
        *,
        supply_v: float | None = None,
        rssi_dbm: float | None = None,
    ) -> AlarmChange | None:
        """Take one reading; returns the change it caused, if any."""
        self.last_time_s = time_s
        if supply_v is not None or rssi_dbm is not None:
            self.health = Health(
                supply_v=supply_v if supply_v is not None else self.health.supply_v,
                rssi_dbm=rssi_dbm if rssi_dbm is not None else self.health.rssi_dbm,
                time_s=time_s,
            )
        lo_hi = self.plausible_v
        fault = vwc_pct is None or (
            lo_hi is not None and (sensor_v is None or not lo_hi[0] <= sensor_v <= lo_hi[1])
        )
        if fault:
            self._under = 0
            self.vwc_pct = None
            return self._go("fault", time_s, None)
        assert vwc_pct is not None
        self.vwc_pct = vwc_pct
        p = self.policy
        if vwc_pct < p.threshold_pct:
            self._under += 1
        else:
            self._under = 0
        if self.state == "dry" or (self._was_dry and self.state in ("stale", "fault")):
            new = "ok" if vwc_pct > p.threshold_pct + p.hysteresis_pct else "dry"
        else:
            new = "dry" if self._under >= p.debounce else "ok"
        self._was_dry = new == "dry"
        return self._go(new, time_s, vwc_pct)

    def update_reading(self, reading: SensorReading) -> AlarmChange | None:
        """`update` from a converted reading."""
        return self.update(
            reading.vwc_pct,
            reading.sensor_v,
            reading.time_s,
            supply_v=reading.supply_v,
            rssi_dbm=reading.rssi_dbm,
        )

    def check(self, time_s: float) -> AlarmChange | None:
        """Mark the subfield stale when its latest reading is older than `max_age_s`."""
        if self.last_time_s is None or self.state in ("unknown", "stale"):
            return None
        if time_s - self.last_time_s <= self.policy.max_age_s:
            return None
        self._under = 0
        self.vwc_pct = None
        return self._go("stale", time_s, None)

    def age_s(self, time_s: float) -> float | None:
        """Seconds since the latest reading, None before the first."""
        return None if self.last_time_s is None else time_s - self.last_time_s

    def _go(self, state: str, time_s: float, vwc_pct: float | None) -> AlarmChange | None:
        if state == self.state:
            return None
        change = AlarmChange(self.subfield, self.state, state, time_s, vwc_pct)
        self.state = state
        return change
