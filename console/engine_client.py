"""`InProcessClient`: the console's EngineClient for an engine running in the same process."""

from __future__ import annotations

import json
from collections.abc import AsyncIterator, Awaitable
from typing import Any

from core.engine import Engine, Subscription
from core.errors import FieldwatchError

Message = dict[str, Any]


class InProcessClient:
    """Talks to an in-process `Engine` with exactly the messages a socket client would see.

    Messages are passed through a JSON round trip, so the console never depends on anything
    a socket could not carry (tuples, numpy numbers, shared mutable dicts).
    """

    def __init__(self, engine: Engine, *, maxsize: int | None = None) -> None:
        self._engine = engine
        self._maxsize = maxsize
        self._sub: Subscription | None = None

    async def connect(self) -> Message:
        """Subscribe and return the snapshot taken at the same instant."""
        if self._sub is not None:
            self._sub.close()
        snapshot, self._sub = self._engine.attach(self._maxsize)
        return _wire(snapshot)

    async def events(self) -> AsyncIterator[Message]:
        """Events after the snapshot; ends when closed or dropped for reading too slowly."""
        sub = self._sub
        if sub is None:
            raise FieldwatchError("not connected: call connect() first")
        async for message in sub:
            yield _wire(message)

    def command(self, cmd: Message) -> Awaitable[Message]:
        """One command -> its reply (`ok` false for anything malformed, never an exception).

        A plain function returning the awaitable: the e-stop latch's generation is read when
        the command is sent, not when a task gets round to it, so a `reset` sent before an
        `estop` can never clear it (the service does the same on each line's arrival).
        """
        return self._command(cmd, self._engine.latch_generation)

    async def _command(self, cmd: Message, seen: int) -> Message:
        try:
            wire = _wire(cmd)
        except (TypeError, ValueError) as exc:
            cid = cmd.get("id") if isinstance(cmd, dict) else None
            return {
                "type": "reply",
                "id": cid if isinstance(cid, int | str) else None,
                "ok": False,
                "error": f"command is not JSON: {exc}",
            }
        return _wire(await self._engine.handle(wire, seen_latch=seen))

    async def close(self) -> None:
        """Stop receiving events; the engine and the robot carry on."""
        if self._sub is not None:
            self._sub.close()
            self._sub = None


def _wire(message: Any) -> Any:
    return json.loads(json.dumps(message, allow_nan=False))
