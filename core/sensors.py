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
