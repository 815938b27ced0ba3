"""`fieldwatch export`: stored readings, inspections or events as CSV or one JSON document."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, TextIO

from core.clock import iso_utc, parse_iso
from core.config import load_config
from core.errors import InputError
from core.paths import DB_NAME, data_dir
from core.protocol import InspectionResult
from core.store import Store, StoreError

KINDS = ("readings", "inspections", "events")

READING_COLUMNS = (
    "time",
    "subfield",
    "node",
    "channel",
    "raw",
    "pin_v",
    "sensor_v",
    "vwc_pct",
    "state",
    "supply_v",
    "rssi_dbm",
)
INSPECTION_COLUMNS = (
    "id",
    "time",
    "mission",
    "subfield",
    "verdict",
    "mean_vwc_pct",
    "min_vwc_pct",
    "max_vwc_pct",
    "sensor_vwc_pct",
    "threshold_pct",
    "reason",
    "viewpoints",
)
EVENT_COLUMNS = ("id", "time", "kind", "payload")
COLUMNS = {"readings": READING_COLUMNS, "inspections": INSPECTION_COLUMNS, "events": EVENT_COLUMNS}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="export stored readings, inspections or events",
        description="Write stored history to stdout as CSV (with a header) or one JSON document. "
        "Reads the database without changing it. No database in the default data directory "
        "(nothing stored yet) exports nothing; none in a directory given with --data-dir or "
        "the config's [storage] data_dir is an error.",
    )
    p.add_argument("what", choices=KINDS, help="which history to export")
    p.add_argument(
        "--since",
        metavar="ISO",
        help="only records at or after this time (ISO 8601; no offset means UTC)",
    )
    p.add_argument("--format", choices=("csv", "json"), default="csv", help="default: csv")
    p.add_argument(
        "--json", action="store_const", dest="format", const="json", help="same as --format json"
    )
    p.add_argument(
        "--data-dir",
        metavar="D",
        help="data directory (default: from --config, else $XDG_DATA_HOME/fieldwatch)",
    )
    p.add_argument("--config", metavar="F", help="config file whose [storage] data_dir to use")
    p.set_defaults(run=run)


def _reading_record(r: Any) -> dict[str, Any]:
    return {
        "time": iso_utc(r.time_s),
        "subfield": r.subfield,
        "node": r.node,
        "channel": r.channel,
        "raw": r.raw,
        "pin_v": r.pin_v,
        "sensor_v": r.sensor_v,
        "vwc_pct": r.vwc_pct,
        "state": r.state,
        "supply_v": r.supply_v,
        "rssi_dbm": r.rssi_dbm,
    }


def _inspection_record(i: InspectionResult) -> dict[str, Any]:
    return {
        "id": i.id,
        "time": iso_utc(i.time_s),
        "mission": i.mission,
        "subfield": i.subfield,
        "verdict": i.verdict,
        "mean_vwc_pct": i.mean_vwc_pct,
        "min_vwc_pct": i.min_vwc_pct,
        "max_vwc_pct": i.max_vwc_pct,
        "sensor_vwc_pct": i.sensor_vwc_pct,
        "threshold_pct": i.threshold_pct,
        "reason": i.reason,
        "viewpoints": [
            {
                "cell": [v.cell[0], v.cell[1]],
                "vwc_pct": v.vwc_pct,
                "mean_gray": v.mean_gray,
                "soil_fraction": v.soil_fraction,
                "in_range": v.in_range,
                "reason": v.reason,
                "frame": None if v.frame is None else str(v.frame),
            }
            for v in i.viewpoints
        ],
    }


def _records(store: Store, what: str, since: float | None) -> Iterator[dict[str, Any]]:
    if what == "readings":
        return (_reading_record(r) for r in store.iter_readings(since))
    if what == "inspections":
        return (_inspection_record(i) for i in store.inspections(since))
    return (
        {"id": e.id, "time": iso_utc(e.time_s), "kind": e.kind, "payload": e.payload}
        for e in store.iter_events(since)
    )


def _csv_cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, dict | list):
        return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(",", ":"))
    if isinstance(value, bool):
        return "true" if value else "false"
    return value


def write_csv(out: TextIO, columns: tuple[str, ...], records: Iterable[dict[str, Any]]) -> None:
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(columns)
    for rec in records:
        writer.writerow([_csv_cell(rec[c]) for c in columns])


def write_json(out: TextIO, records: Iterable[dict[str, Any]]) -> None:
    """One JSON array, written as it is read so a long history never sits in memory."""
    out.write("[")
    first = True
    for rec in records:
        out.write("\n" if first else ",\n")
        out.write(json.dumps(rec, ensure_ascii=False, allow_nan=False))
        first = False
    out.write("]\n" if first else "\n]\n")


def _database(args: argparse.Namespace) -> tuple[Path, str | None]:
    """The database file, and where its directory was named (None: the default one)."""
    override: str | Path | None = args.data_dir
    named = "--data-dir" if override is not None else None
    if override is None and args.config is not None:
        override = load_config(args.config).storage.data_dir
        named = f"[storage] data_dir of {args.config}" if override is not None else None
    return data_dir(override, create=False) / DB_NAME, named


def _open(db: Path, named: str | None) -> Store | None:
    """The database, read-only; None when the default data directory has none yet.

    A directory the user named that holds no database is a mistyped path far more often
    than an empty history: it is bad input, as an unreadable or foreign file is.
    """
    try:
        present = db.exists()
    except OSError as exc:  # a directory on the way the user may not enter
        raise InputError(f"{db}: cannot read the database ({exc.strerror})") from None
    if not present:
        if named is None:
            return None
        raise InputError(f"{db.parent}: no fieldwatch database here (no {DB_NAME}; check {named})")
    if not db.is_file():
        raise InputError(f"{db}: not a database file")
    try:
        return Store.open(db, readonly=True)
    except StoreError as exc:  # cannot be opened: permissions, a broken file system
        raise InputError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    since = None if args.since is None else parse_iso(args.since)
    db, named = _database(args)
    out = sys.stdout
    store = _open(db, named)
    if store is None:
        _write(out, args.format, args.what, iter(()))
    else:
        with store:
            _write(out, args.format, args.what, _records(store, args.what, since))
    out.flush()
    return 0


def _write(out: TextIO, fmt: str, what: str, records: Iterable[dict[str, Any]]) -> None:
    if fmt == "json":
        write_json(out, records)
    else:
        write_csv(out, COLUMNS[what], records)
