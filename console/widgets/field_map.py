"""The field map panel: the shared map renderer fitted to the panel, redrawn only on change."""

from __future__ import annotations

import io
from typing import Any

from rich.console import Console, Group
from rich.text import Text
from textual.events import Resize
from textual.widgets import Static

from console.maprender import render_map
from console.widgets.model import ConsoleState
from core.grid import FieldMap, field_map_from_dict
from core.planner import trace

MIN_GRID_ROWS = 3


def map_arguments(state: ConsoleState) -> dict[str, Any]:
    """The keyword arguments of `render_map` for the console's state (pure)."""
    mission = state.mission
    # Paths travel as waypoints (smoothed legs); the map marks every cell between them.
    return {
        "path": trace(mission.path) if mission else (),
        "driven": trace(mission.driven) if mission else (),
        "viewpoints": mission.viewpoints if mission else (),
        "robot": state.robot.pose,
        "states": state.states(),
        "arrows": True,
    }


def fit_map(fmap: FieldMap, cols: int, rows: int, **args: Any) -> tuple[Text, Text]:
    """(grid, legend) of `render_map` so that both fit `cols` x `rows` (pure).

    The grid is cropped, never wrapped; the legend wraps to the width. The grid gets the
    rows the legend leaves (it is shrunk further when the legend needs more).
    """
    console = Console(width=cols, file=io.StringIO())
    grid_rows = rows
    while True:
        grid = render_map(fmap, max_size=(cols, grid_rows), legend=False, **args)
        full = render_map(fmap, max_size=(cols, grid_rows), legend=True, **args)
        n = len(grid.plain.split("\n"))
        legend = Text("\n").join(full.split("\n", allow_blank=True)[n:])
        legend.rstrip()
        legend.no_wrap = False
        height = n + len(legend.wrap(console, cols))
        if height <= rows or grid_rows <= MIN_GRID_ROWS:
            return grid, legend
        grid_rows = max(MIN_GRID_ROWS, grid_rows - (height - rows))


class FieldMapPanel(Static):
    """The grid with path, driven part, viewpoints, robot and subfield states; fits its panel."""

    DEFAULT_CSS = """
    FieldMapPanel { width: 1fr; height: 1fr; }
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._fmap: FieldMap | None = None
        self._map_version = -1
        self._last_key: Any = None
        self._state: ConsoleState | None = None
        self.grid = Text()
        """The grid the panel shows now (rows of characters, see console.maprender)."""
        self.legend = Text()

    @property
    def text(self) -> str:
        """Plain text of what the panel shows."""
        return self.grid.plain + "\n" + self.legend.plain

    def show(self, state: ConsoleState) -> None:
        self._state = state
        if state.map is None:
            self._set(Text("no field map yet", style="dim"), Text(), None)
            return
        if state.map_version != self._map_version:
            self._fmap = field_map_from_dict(state.map)
            self._map_version = state.map_version
        cols, rows = max(self.content_size.width, 8), max(self.content_size.height, 4)
        mission = state.mission
        key = (
            self._map_version,
            cols,
            rows,
            (mission.path, mission.driven, mission.viewpoints) if mission else None,
            state.robot.pose,
            tuple(sorted(state.states().items())),
        )
        if key == self._last_key:
            return
        assert self._fmap is not None
        self._set(*fit_map(self._fmap, cols, rows, **map_arguments(state)), key)

    def _set(self, grid: Text, legend: Text, key: Any) -> None:
        self._last_key = key
        self.grid, self.legend = grid, legend
        self.update(Group(grid, legend))

    def on_resize(self, event: Resize) -> None:
        if self._state is not None:
            self.show(self._state)
