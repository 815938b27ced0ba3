"""`fieldwatch ports`: the serial ports this machine has, likely XBee/FTDI adapters first."""

from __future__ import annotations

import argparse
import dataclasses

from console.output import print_json
from hardware.serialport import list_ports


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ports",
        help="list candidate serial ports",
        description="List serial ports with their description and USB ids; ports on the USB "
        "bridges XBee boards use (FTDI, CP210x) are marked and listed first.",
    )
    p.add_argument("--json", action="store_true", help="print one JSON list of ports")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    ports = list_ports()
    if args.json:
        print_json([dataclasses.asdict(p) for p in ports])
        return 0
    if not ports:
        print("no serial ports found (USB adapter unplugged? see `dmesg | tail`)")
        return 0
    width = max(len(p.device) for p in ports)
    for p in ports:
        mark = "xbee?" if p.likely_xbee else "     "
        ids = f"{p.vid:04x}:{p.pid:04x}" if p.vid is not None and p.pid is not None else ""
        text = "  ".join(
            filter(None, (p.description, ids, p.serial_number and f"SN {p.serial_number}"))
        )
        print(f"{p.device:<{width}}  {mark}  {text}".rstrip())
    return 0
