"""Sensor samples from the field network, their conversion to moisture and the alarm policy."""

from __future__ import annotations

from dataclasses import dataclass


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


@dataclass(frozen=True)
class AlarmPolicy:
    """When a subfield's sensor counts as dry, cleared, stale or faulty."""

    threshold_pct: float = 20.0
    hysteresis_pct: float = 3.0
    debounce: int = 3
    """Consecutive readings under the threshold before the alarm is raised."""
    max_age_s: float = 120.0
    """A reading older than this is stale: shown as missing, never as the last value."""
