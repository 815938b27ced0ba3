"""Which subfield each configured sensor lies in, checked against the subfield it says it watches.

Subfields are named S1, S2, ... in reading order of the map, so nothing but its
position ties a sensor in the ground to a subfield. `match_sensors` finds the subfield
at each sensor's `position_mm` on a field map and refuses a sensor that lies in no
subfield, or in another one than its `subfield` key says (a pure function).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from core.errors import InputError
from core.grid import Cell, FieldMap
from core.sensors import SensorSpec


@dataclass(frozen=True)
class SensorPlace:
    """One sensor on the map: the subfield it watches and, when its position is given, where."""

    index: int
    """Its place in the configuration's `[[sensors]]` list."""
    spec: SensorSpec
    cell: Cell | None
    """The map cell of its position; None when the configuration gives none."""
    found: str | None
    """The subfield at its position (its `subfield`, since it was checked); None: no position."""


def _label(fmap: FieldMap) -> dict[int, str]:
    return {k: s.id for k, s in enumerate(fmap.subfields, start=1)}


def subfield_at(fmap: FieldMap, x_mm: float, y_mm: float) -> str | tuple[str, ...] | None:
    """The subfield whose soil holds field point (x, y): its id; None when none does; the
    ids when it lies between several (on a path cell whose neighbours are different soils).

    The cell holding the point decides; on a cell that is not soil (a bed's edge falls
    inside a cell), the soil of the four cells whose centres surround the point.
    """
    if fmap.soil is None:
        return None
    ids = _label(fmap)
    rows, cols = fmap.shape
    here = fmap.cell_at_mm(x_mm, y_mm)
    if not fmap.in_bounds(here):
        return None
    if int(fmap.soil[here]) in ids:
        return ids[int(fmap.soil[here])]
    r0 = math.floor(y_mm / fmap.cell_mm - 0.5)
    c0 = math.floor(x_mm / fmap.cell_mm - 0.5)
    near = {
        ids[int(fmap.soil[r, c])]
        for r in (r0, r0 + 1)
        for c in (c0, c0 + 1)
        if 0 <= r < rows and 0 <= c < cols and int(fmap.soil[r, c]) in ids
    }
    if not near:
        return None
    return near.pop() if len(near) == 1 else tuple(sorted(near))


def _who(index: int, spec: SensorSpec) -> str:
    return f"sensors[{index}] (node {spec.node})"


def match_sensors(fmap: FieldMap, sensors: Sequence[SensorSpec]) -> tuple[SensorPlace, ...]:
    """Each sensor's place on the map; raises InputError (one line) for a sensor whose
    position lies outside the field, in no subfield, or in another subfield than its own."""
    out = []
    for i, spec in enumerate(sensors):
        if spec.position_mm is None:
            out.append(SensorPlace(i, spec, None, None))
            continue
        x, y = spec.position_mm
        where = f"{_who(i, spec)} at ({x:g}, {y:g}) mm"
        found = subfield_at(fmap, x, y)
        if isinstance(found, tuple):
            raise InputError(
                f"{where} lies between subfields {' and '.join(found)}, "
                f"not inside {spec.subfield}: move its position into the bed"
            )
        if found is None:
            raise InputError(
                f"{where} lies outside every subfield (its subfield is {spec.subfield})"
            )
        if found != spec.subfield:
            raise InputError(
                f"{where} lies in subfield {found}, but its subfield is {spec.subfield}"
            )
        out.append(SensorPlace(i, spec, fmap.cell_at_mm(x, y), found))
    return tuple(out)


def sensor_cells(places: Sequence[SensorPlace]) -> dict[str, Cell]:
    """Subfield id -> the cell of its sensor, for the sensors whose position is given."""
    return {p.spec.subfield: p.cell for p in places if p.cell is not None}
