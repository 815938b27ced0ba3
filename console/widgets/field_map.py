"""The field map panel: the shared map renderer fitted to the panel, redrawn only on change."""

from __future__ import annotations

from typing import Any

from rich.text import Text
from textual.events import Resize
from textual.widgets import Static

from console.maprender import render_map
from console.widgets.model import ConsoleState
from core.grid import FieldMap, field_map_from_dict


def map_arguments(state: ConsoleState) -> dict[str, Any]:
    """The keyword arguments of `render_map` for the console's state (pure)."""
    mission = state.mission
    return {
        "path": mission.path if mission else (),
        "driven": mission.driven if mission else (),
        "viewpoints": mission.viewpoints if mission else (),
        "robot": state.robot.pose,
        "states": state.states(),
    }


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
        self.text: Text = Text()
        """What the panel shows now."""

    def show(self, state: ConsoleState) -> None:
        self._state = state
        if state.map is None:
            self._set(Text("no field map yet", style="dim"), None)
            return
        if state.map_version != self._map_version:
            self._fmap = field_map_from_dict(state.map)
            self._map_version = state.map_version
        size = (max(self.content_size.width, 10), max(self.content_size.height, 4))
        args = map_arguments(state)
        key = (
            self._map_version,
            size,
            args["path"],
            args["driven"],
            args["viewpoints"],
            args["robot"],
            tuple(sorted(args["states"].items())),
        )
        if key == self._last_key:
            return
        assert self._fmap is not None
        self._set(render_map(self._fmap, max_size=size, legend=True, **args), key)

    def _set(self, text: Text, key: Any) -> None:
        self._last_key = key
        self.text = text
        self.update(text)

    def on_resize(self, event: Resize) -> None:
        if self._state is not None:
            self.show(self._state)
