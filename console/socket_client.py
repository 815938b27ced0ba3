"""`SocketClient`: the console's EngineClient for a `fieldwatch serve` control socket.

It speaks the JSON lines of docs/service.md. `connect()` raises `ServiceUnavailable`
when nothing listens; `events()` ends when the connection drops; `reconnecting()` waits
for the service to come (back) and yields a fresh connection each time.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

from core.errors import DeviceError, FieldwatchError

Message = dict[str, Any]
_END = object()
# A snapshot carries the whole map; allow big lines.
_LINE_LIMIT = 64 << 20


class ServiceUnavailable(DeviceError):
    """No fieldwatch service answers on the socket."""


class SocketClient:
    """A connection to `fieldwatch serve` over its Unix socket (`console.client.EngineClient`).

    Replies are matched to commands by `id`: the client sends its own ids on the wire and
    gives back the caller's `id` in the reply. A command never raises: a lost connection
    or a missing reply becomes `ok: false`.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        connect_timeout_s: float = 5.0,
        reply_timeout_s: float = 30.0,
        max_events: int = 100_000,
    ) -> None:
        self.path = Path(path)
        self.connect_timeout_s = connect_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.max_events = max_events
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._events: asyncio.Queue[Any] = asyncio.Queue()
        self._waiting: dict[int, asyncio.Future[Message]] = {}
        self._ids = itertools.count(1)
        self._task: asyncio.Task[None] | None = None
        self.lost: str | None = None
        """Why the connection ended (None while connected or after `close`)."""

    @property
    def connected(self) -> bool:
        return self._task is not None and not self._task.done()

    async def connect(self) -> Message:
        """Connect and return the snapshot; `ServiceUnavailable` when nothing answers."""
        await self.close()
        self.lost = None
        self._events = asyncio.Queue()
        try:
            reader, writer = await asyncio.wait_for(
                asyncio.open_unix_connection(str(self.path), limit=_LINE_LIMIT),
                self.connect_timeout_s,
            )
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            raise ServiceUnavailable(
                f"no fieldwatch service at {self.path} ({exc.strerror or exc})"
            ) from None
        except PermissionError:
            raise ServiceUnavailable(
                f"{self.path}: permission denied (the socket's group decides who may connect)"
            ) from None
        except (TimeoutError, OSError) as exc:
            raise ServiceUnavailable(
                f"cannot connect to {self.path}: {exc or 'timed out'}"
            ) from None
        try:
            line = await asyncio.wait_for(reader.readline(), self.connect_timeout_s)
            snapshot = json.loads(line) if line else None
        except (TimeoutError, ValueError, ConnectionError) as exc:
            writer.close()
            raise ServiceUnavailable(f"{self.path}: no snapshot from the service ({exc})") from None
        if not isinstance(snapshot, dict) or snapshot.get("type") != "snapshot":
            writer.close()
            raise ServiceUnavailable(f"{self.path}: the service did not send a snapshot first")
        self._reader, self._writer = reader, writer
        self._task = asyncio.create_task(self._read(reader), name="socket client reader")
        return snapshot

    async def _read(self, reader: asyncio.StreamReader) -> None:
        reason = "connection closed by the service"
        try:
            while True:
                line = await reader.readline()
                if not line:
                    break
                try:
                    message = json.loads(line)
                except ValueError:
                    continue  # not ours to fix; the next line is whole again
                if not isinstance(message, dict):
                    continue
                if message.get("type") == "reply":
                    rid = message.get("id")
                    fut = self._waiting.pop(rid, None) if isinstance(rid, int) else None
                    if fut is not None and not fut.done():
                        fut.set_result(message)
                    continue
                if self._events.qsize() >= self.max_events:
                    reason = f"more than {self.max_events} events unread"
                    break
                self._events.put_nowait(message)
        except (ConnectionError, OSError, ValueError) as exc:
            reason = f"connection lost: {exc}"
        except asyncio.CancelledError:
            reason = "closed"
            raise
        finally:
            self.lost = reason
            self._events.put_nowait(_END)
            for fut in self._waiting.values():
                if not fut.done():
                    fut.set_result({"ok": False, "error": reason})
            self._waiting.clear()
            if self._writer is not None:
                self._writer.close()

    async def events(self) -> AsyncIterator[Message]:
        """Events after the snapshot, in order; ends when the connection is lost or closed."""
        if self._task is None:
            raise FieldwatchError("not connected: call connect() first")
        queue = self._events
        while True:
            item = await queue.get()
            if item is _END:
                queue.put_nowait(_END)
                return
            yield item

    async def command(self, cmd: Message) -> Message:
        """Send one command and return its reply (the caller's `id` given back)."""
        cid = cmd.get("id") if isinstance(cmd, dict) else None
        if not isinstance(cmd, dict):
            return _reply(cid, False, "a command is a JSON object")
        if not self.connected or self._writer is None:
            return _reply(cid, False, f"not connected to {self.path}")
        wire_id = next(self._ids)
        try:
            data = json.dumps({**cmd, "id": wire_id}, allow_nan=False) + "\n"
        except (TypeError, ValueError) as exc:
            return _reply(cid, False, f"command is not JSON: {exc}")
        fut: asyncio.Future[Message] = asyncio.get_running_loop().create_future()
        self._waiting[wire_id] = fut
        try:
            self._writer.write(data.encode())
            await self._writer.drain()
            reply = await asyncio.wait_for(fut, self.reply_timeout_s)
        except TimeoutError:
            return _reply(cid, False, f"no reply within {self.reply_timeout_s:g} s")
        except (ConnectionError, OSError) as exc:
            return _reply(cid, False, f"connection lost: {exc}")
        finally:
            self._waiting.pop(wire_id, None)
        return {**reply, "type": "reply", "id": cid}

    async def close(self) -> None:
        """Disconnect. Never stops the engine or the robot."""
        task, self._task = self._task, None
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if writer is not None:
            with contextlib.suppress(Exception):
                await writer.wait_closed()
        self.lost = None


def _reply(cid: Any, ok: bool, error: str) -> Message:
    return {"type": "reply", "id": cid, "ok": ok, "error": error}


async def wait_for_service(
    path: str | Path,
    *,
    timeout_s: float | None = None,
    backoff: tuple[float, float] = (0.1, 2.0),
    sleep: Callable[[float], Awaitable[Any]] = asyncio.sleep,
) -> tuple[SocketClient, Message]:
    """Try to connect until the service answers: (client, snapshot). `ServiceUnavailable`
    once `timeout_s` of waiting (sum of the backoff sleeps) has passed."""
    delay, waited = backoff[0], 0.0
    while True:
        client = SocketClient(path)
        try:
            return client, await client.connect()
        except ServiceUnavailable:
            if timeout_s is not None and waited >= timeout_s:
                raise
        await sleep(delay)
        waited += delay
        delay = min(delay * 2, backoff[1])


async def reconnecting(
    path: str | Path,
    *,
    backoff: tuple[float, float] = (0.1, 2.0),
    sleep: Callable[[float], Awaitable[Any]] = asyncio.sleep,
) -> AsyncIterator[tuple[SocketClient, Message]]:
    """Each time the service is (back) up: a connected client and its snapshot.

    Read `client.events()` until it ends; the next iteration waits for the service again.
    """
    while True:
        client, snapshot = await wait_for_service(path, backoff=backoff, sleep=sleep)
        try:
            yield client, snapshot
        finally:
            await client.close()
