"""The one interface the console talks to, whether its engine is in-process or a service.

Everything crossing it is a JSON-shaped dict as specified in docs/control-protocol.md,
so the console is written once for both `fieldwatch console` and `--attach SOCKET`.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Any, Protocol

Message = dict[str, Any]


class EngineClient(Protocol):
    """A connection to an engine: one snapshot, then events; commands get one reply each."""

    async def connect(self) -> Message:
        """Connect and return the snapshot (`{"type": "snapshot", ...}`)."""
        ...

    def events(self) -> AsyncIterator[Message]:
        """Events after the snapshot, in order; ends when the connection is lost."""
        ...

    async def command(self, cmd: Message) -> Message:
        """Send one command (`{"cmd": ...}`) and return its reply (`{"type": "reply", ...}`)."""
        ...

    async def close(self) -> None:
        """Disconnect. Never stops the engine or the robot."""
        ...
