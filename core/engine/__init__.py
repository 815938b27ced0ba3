"""The engine, made of parts: `Engine` wires a monitor, a mission queue and runner, a command
handler and housekeeping around one shared live state, its event bus and the e-stop latch."""

from core.engine.engine import Engine
from core.engine.settings import EngineSettings
from core.engine.snapshot import map_block
from core.engine.subscription import Subscription

__all__ = ["Engine", "EngineSettings", "Subscription", "map_block"]
