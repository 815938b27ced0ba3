"""The snapshot: the engine's live state at one instant, as `core.events.EngineState`."""

from __future__ import annotations

from core.events import Message
from core.grid import FieldMap, field_map_to_dict


def map_block(fmap: FieldMap) -> Message:
    """The snapshot's `map`: the `fieldwatch map --json` document plus each subfield's sensor."""
    block = field_map_to_dict(fmap)
    for sub in block.get("subfields", []):
        cell = fmap.sensors.get(sub["id"])
        sub["sensor"] = None if cell is None else [int(cell[0]), int(cell[1])]
    return block
