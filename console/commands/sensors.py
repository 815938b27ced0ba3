"""`fieldwatch sensors`: live decoded sensor readings from an XBee coordinator."""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time
from collections.abc import Iterator
from typing import Any

from console.cli import checked, setting
from console.output import print_json
from core.checks import at_least_one, positive
from core.clock import iso_utc
from core.errors import InputError
from core.sensors import SensorSample, SensorSpec, convert, find_spec
from hardware.sensor_feed import MODES, FeedStats, XBeeSensorFeed

SIM = "sim"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sensors",
        help="live decoded sensor readings from an XBee coordinator",
        description="Decode what the coordinator XBee receives and print one line per reading, "
        "with drop counts. With --config, readings are matched to their subfield and converted "
        "to VWC %. Runs until interrupted or --count readings.",
    )
    p.add_argument(
        "--port",
        help="serial port or pyserial URL of the coordinator (`sim`: a simulated network); "
        "default: [network] port of --config",
    )
    p.add_argument("--mode", choices=MODES, help="coordinator's mode: AP=1, AP=2 or transparent")
    p.add_argument(
        "--baud",
        type=setting("network.baudrate"),
        help="baud rate (default 9600, or [network] baudrate)",
    )
    p.add_argument("--config", help="fieldwatch TOML config: sensors, ADC and curves")
    p.add_argument("--count", type=checked(at_least_one, int), help="stop after N readings")
    p.add_argument(
        "--idle-timeout",
        type=checked(positive),
        metavar="S",
        help="stop with status 1 when no reading comes for S seconds",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per reading per line")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    specs: tuple[SensorSpec, ...] | None = None
    port, mode, baud = args.port, args.mode, args.baud
    if args.config:
        from core.config import load_config

        config = load_config(args.config)
        specs = config.sensors
        port = port or config.network.port
        mode = mode or config.network.mode
        baud = baud or config.network.baudrate
    if not port:
        raise InputError("no coordinator port: give --port (or a --config with [network] port)")
    mode = mode or "api1"
    with contextlib.ExitStack() as stack:
        if port == SIM:
            specs = specs or _paper_sensors()
            port = stack.enter_context(_simulated_network(specs, mode))
        feed = XBeeSensorFeed(
            port, mode, baud or 9600, clock=time.time, specs=specs or (), on_link=_LinkNotes()
        )
        stack.enter_context(feed.start())
        return _print_readings(feed, specs, args)
    return 0  # pragma: no cover - the with block returns


def _print_readings(
    feed: XBeeSensorFeed, specs: tuple[SensorSpec, ...] | None, args: argparse.Namespace
) -> int:
    shown = 0
    last_drops = (0, 0)
    for sample in _samples(feed, args.idle_timeout):
        stats = feed.stats
        record = _record(sample, specs, stats, feed.node_names)
        if args.json:
            print_json(record)
        else:
            drops = (stats.dropped_bytes, stats.bad_frames)
            if drops != last_drops:
                print(f"-- {_drop_text(stats)}", flush=True)
                last_drops = drops
            print(_line(record), flush=True)
        shown += 1
        if args.count is not None and shown >= args.count:
            break
    else:
        if args.idle_timeout is not None:
            print(
                f"fieldwatch: no reading for {args.idle_timeout:g} s ({_drop_text(feed.stats)})",
                file=sys.stderr,
            )
            return 1
    if not args.json:
        print(f"-- {shown} readings; {_drop_text(feed.stats)}", flush=True)
    return 0


def _samples(feed: XBeeSensorFeed, idle_timeout_s: float | None) -> Iterator[SensorSample]:
    yield from feed.iter_samples(idle_timeout_s=idle_timeout_s)


def _record(
    sample: SensorSample,
    specs: tuple[SensorSpec, ...] | None,
    stats: FeedStats,
    names: dict[str, str],
) -> dict[str, Any]:
    record: dict[str, Any] = {
        "time": iso_utc(sample.time_s),
        "node": sample.node,
        "name": names.get(sample.node),
        "channel": sample.channel,
        "raw": sample.raw,
        "volts": round(sample.volts, 4),
        "supply_v": sample.supply_v,
        "rssi_dbm": sample.rssi_dbm,
    }
    if specs is not None:
        spec = find_spec(sample, specs, names)
        record.update(subfield=None, sensor_v=None, vwc_pct=None, state=None)
        if spec is not None:
            reading = convert(sample, spec)
            record.update(
                subfield=reading.subfield,
                sensor_v=round(reading.sensor_v, 4),
                vwc_pct=None if reading.vwc_pct is None else round(reading.vwc_pct, 2),
                state=reading.state,
            )
    record.update(
        frames=stats.frames, dropped_bytes=stats.dropped_bytes, bad_frames=stats.bad_frames
    )
    return record


def _line(r: dict[str, Any]) -> str:
    raw = "-" if r["raw"] is None else str(r["raw"])
    text = f"{r['time'][11:23]}  {r['node']:<16}  {r['channel']}  {raw:>5}  {r['volts']:6.3f} V"
    if "subfield" in r:
        if r["subfield"] is None:
            text += "  (no sensor configured for this node/channel)"
        elif r["vwc_pct"] is None:
            text += f"  {r['subfield']:<4} {r['state']}"
        else:
            text += f"  {r['subfield']:<4} {r['sensor_v']:5.2f} V  {r['vwc_pct']:5.1f} %"
    if r["supply_v"] is not None:
        text += f"  supply {r['supply_v']:.2f} V"
    if r["rssi_dbm"] is not None:
        text += f"  {r['rssi_dbm']:.0f} dBm"
    if r["name"] is not None and r["name"] != r["node"]:
        text += f"  ({r['name']})"
    return text


def _drop_text(stats: FeedStats) -> str:
    return (
        f"frames {stats.frames}, dropped bytes {stats.dropped_bytes}, "
        f"bad frames {stats.bad_frames}, bad lines {stats.bad_lines}"
    )


class _LinkNotes:
    """Says on stderr when the coordinator goes away and when it is back."""

    def __init__(self) -> None:
        self.was_down = False

    def __call__(self, state: str) -> None:
        if state == "down":
            self.was_down = True
            print("fieldwatch: coordinator link down, reconnecting...", file=sys.stderr, flush=True)
        elif state == "up" and self.was_down:
            print("fieldwatch: coordinator link up again", file=sys.stderr, flush=True)


def _paper_sensors() -> tuple[SensorSpec, ...]:
    """The paper's five subfields, one sensor on AD1 each."""
    return tuple(SensorSpec(subfield=f"S{k}", node=f"0013A20041A7000{k}") for k in range(1, 6))


@contextlib.contextmanager
def _simulated_network(specs: tuple[SensorSpec, ...], mode: str) -> Iterator[str]:
    """A coordinator twin with one router per configured sensor node."""
    from hardware.sim.xbee_twin import SimRouter, XBeeCoordinatorTwin
    from hardware.xbee import normalise_node

    if not specs:
        specs = tuple(SensorSpec(subfield=f"S{k}", node=f"0013A20041A7000{k}") for k in range(1, 6))
    channels: dict[str, list[str]] = {}
    for spec in specs:
        channels.setdefault(normalise_node(spec.node), []).append(spec.channel)
    routers = []
    for k, (node, chans) in enumerate(channels.items(), start=1):
        addr = node if len(node) == 16 else f"0013A20041B0{k:04X}"
        routers.append(SimRouter(addr, 0x1000 + k, node, tuple(sorted(chans))))

    def source(node: str, channel: str, t: float) -> float:
        # Each node drifts slowly between moist and dry, out of phase with the others.
        phase = sum(map(ord, node + channel)) % 17
        return 0.55 + 0.3 * math.sin(t / 60.0 + phase)

    api_mode = {"api1": 1, "api2": 2, "text": 0}[mode]
    with XBeeCoordinatorTwin(routers, api_mode=api_mode, interval_s=1.0, source=source) as twin:
        yield twin.port
