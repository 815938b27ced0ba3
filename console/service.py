"""The headless service's control socket: JSON lines over a Unix socket, per docs/service.md.

Each client first gets the engine's snapshot, then every event, one JSON object per line;
it may send commands (one per line) and gets exactly one reply to each, matched by `id`.
A client can never hold the engine up: the engine queues its events without waiting, and
a client is disconnected when its unsent output passes `max_buffer` bytes, when it leaves a
quarter of that unread for `stall_s`, or when its queue in the engine passes its limit.
Malformed lines and unknown commands get `ok: false` and the connection stays open.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import socket
import stat
from collections import deque
from pathlib import Path
from typing import Any

from console.socket_client import SocketClient  # noqa: F401  (older import path of the client)
from core.engine import Engine, Subscription
from core.errors import FieldwatchError, InputError

log = logging.getLogger("fieldwatch.service")

SOCKET_MODE = 0o660
"""Owner and group may connect (and so steer the robot); nobody else."""
DEFAULT_MAX_BUFFER = 4 << 20
"""Bytes a client may leave unread on its socket before it is dropped."""
DEFAULT_MAX_LINE = 64 << 10
"""Longest command line accepted; longer ones are answered `ok: false` and skipped."""
_MAX_IN_FLIGHT = 32
_READ_CHUNK = 64 << 10


class ServiceError(FieldwatchError):
    """The control socket could not be set up."""


def encode(message: Any) -> bytes:
    """One protocol object as one UTF-8 JSON line."""
    return (json.dumps(message, separators=(",", ":"), allow_nan=False) + "\n").encode()


def default_socket_path() -> Path:
    """`$XDG_RUNTIME_DIR/fieldwatch.sock` when that is set (systemd user services, logins),
    else `/tmp/fieldwatch-$USER.sock`."""
    runtime = os.environ.get("XDG_RUNTIME_DIR", "")
    if runtime and Path(runtime).is_absolute():
        return Path(runtime) / "fieldwatch.sock"
    user = os.environ.get("USER") or str(os.getuid())
    return Path("/tmp") / f"fieldwatch-{user}.sock"


class _Client:
    """One connected client: its subscription, its writer, and the tasks serving it."""

    def __init__(
        self,
        service: Service,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        number: int,
    ) -> None:
        self.service = service
        self.reader = reader
        self.writer = writer
        self.name = f"client {number}"
        self.sub: Subscription | None = None
        self.closed = False
        self.drop_reason: str | None = None
        self.commands: set[asyncio.Task[None]] = set()

    def send(self, message: Any) -> bool:
        """Queue one line on the socket without waiting; drop the client when it lags."""
        if self.closed:
            return False
        try:
            data = encode(message)
        except (TypeError, ValueError) as exc:
            log.error("%s: message not encodable, skipped: %s", self.name, exc)
            return True
        transport = self.writer.transport
        if transport.is_closing():
            self.close("connection closing")
            return False
        self.writer.write(data)
        if transport.get_write_buffer_size() > self.service.max_buffer:
            self.close(f"more than {self.service.max_buffer} bytes unread")
            return False
        return True

    def close(self, reason: str | None = None) -> None:
        if self.closed:
            return
        self.closed = True
        self.drop_reason = reason
        if reason:
            log.warning("%s dropped: %s", self.name, reason)
            self.service.drops.append(reason)
        if self.sub is not None:
            self.sub.close()
        # abort(), not close(): a slow client's unsent bytes are thrown away, not waited for.
        self.writer.transport.abort()

    async def serve(self, engine: Engine) -> None:
        snapshot, self.sub = engine.attach(self.service.max_events)
        if not self.send(snapshot):
            return
        pump = asyncio.create_task(self._pump(), name=f"{self.name} events")
        try:
            await self._read_commands(engine)
        finally:
            pump.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await pump
            for t in list(self.commands):
                t.cancel()
            self.close()

    def backlog(self) -> int:
        """Bytes written to this client's socket that it has not taken yet."""
        return self.writer.transport.get_write_buffer_size()

    async def _pump(self) -> None:
        assert self.sub is not None
        sub = self.sub
        high = self.service.max_buffer // 4
        while not self.closed:
            try:
                message = await sub.get()
            except EOFError:
                self.close(sub.dropped)
                return
            if not self.send(message):
                return
            # Send whatever else is waiting in one go, up to a quarter of the allowance.
            while not self.closed and sub.pending() and self.backlog() <= high:
                try:
                    message = sub.get_nowait()
                except (LookupError, EOFError):
                    break
                if not self.send(message):
                    return
            if self.backlog() > high:
                # Only this client's task waits here; the engine keeps queueing its events
                # (and drops it if they pile up past the subscription's limit).
                try:
                    await asyncio.wait_for(self.writer.drain(), self.service.stall_s)
                except TimeoutError:
                    self.close(
                        f"not reading: {self.backlog()} bytes unsent for {self.service.stall_s:g} s"
                    )
                    return
                except (ConnectionError, OSError):
                    self.close()
                    return

    async def _read_commands(self, engine: Engine) -> None:
        buf = bytearray()
        skipping = False
        limit = self.service.max_line
        while not self.closed:
            try:
                chunk = await self.reader.read(_READ_CHUNK)
            except (ConnectionError, OSError):
                return
            if not chunk:
                return
            buf += chunk
            while True:
                nl = buf.find(b"\n")
                if nl < 0:
                    if len(buf) > limit and not skipping:
                        skipping = True
                        self.send(_refuse(f"line longer than {limit} bytes"))
                    if skipping:
                        buf.clear()
                    break
                line = bytes(buf[:nl])
                del buf[: nl + 1]
                if skipping:
                    skipping = False  # the tail of the over-long line
                    continue
                if len(line) > limit:
                    self.send(_refuse(f"line longer than {limit} bytes"))
                    continue
                if line.strip():
                    self._command(engine, line)

    def _command(self, engine: Engine, line: bytes) -> None:
        if len(self.commands) >= _MAX_IN_FLIGHT:
            self.send(_refuse(f"more than {_MAX_IN_FLIGHT} commands waiting for replies"))
            return
        # Each command runs on its own, so a slow one (reset, refresh_map) never holds up
        # an e-stop sent after it; replies are matched by id.
        task = asyncio.create_task(self._reply(engine, line))
        self.commands.add(task)
        task.add_done_callback(self.commands.discard)

    async def _reply(self, engine: Engine, line: bytes) -> None:
        reply = await engine.handle_line(line)
        self.send(reply)


def _refuse(error: str) -> dict[str, Any]:
    return {"type": "reply", "id": None, "ok": False, "error": error}


class Service:
    """An asyncio Unix-socket server for one engine (start/stop, or `async with`)."""

    def __init__(
        self,
        engine: Engine,
        socket_path: str | Path,
        *,
        mode: int = SOCKET_MODE,
        max_buffer: int = DEFAULT_MAX_BUFFER,
        max_line: int = DEFAULT_MAX_LINE,
        max_events: int | None = None,
        stall_s: float = 5.0,
    ) -> None:
        self.engine = engine
        self.path = Path(socket_path)
        self.mode = mode
        self.max_buffer = max_buffer
        self.max_line = max_line
        self.max_events = max_events
        """Events a client may have queued in the engine (None: the engine's default)."""
        self.stall_s = stall_s
        """A client that leaves a quarter of `max_buffer` unread this long is dropped."""
        self._server: asyncio.base_events.Server | None = None
        self._clients: set[_Client] = set()
        self._count = 0
        self._inode: int | None = None
        self.drops: deque[str] = deque(maxlen=100)
        """Why clients were disconnected by the service, latest last."""

    @property
    def clients(self) -> int:
        """Clients connected now."""
        return len(self._clients)

    async def start(self) -> Service:
        """Listen on the socket (created with `mode`); refuse a socket a live service holds."""
        await self._clear_stale()
        old = os.umask(0o777 & ~self.mode)
        try:
            self._server = await asyncio.start_unix_server(self._accept, path=str(self.path))
        except OSError as exc:
            raise ServiceError(f"{self.path}: cannot listen ({exc.strerror or exc})") from None
        finally:
            os.umask(old)
        os.chmod(self.path, self.mode)
        self._inode = os.stat(self.path).st_ino
        log.info("listening on %s (mode %o)", self.path, self.mode)
        return self

    async def _clear_stale(self) -> None:
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            if not self.path.parent.is_dir():
                raise InputError(
                    f"{self.path}: directory {self.path.parent} does not exist"
                ) from None
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise InputError(f"{self.path}: exists and is not a socket; not touching it")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        probe.settimeout(1.0)
        try:
            probe.connect(str(self.path))
        except (ConnectionRefusedError, FileNotFoundError):
            # Nobody listens: a service that died left it behind.
            log.info("removing stale socket %s", self.path)
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
            return
        except OSError as exc:
            raise ServiceError(f"{self.path}: cannot check the socket ({exc})") from None
        finally:
            probe.close()
        raise InputError(f"{self.path}: another fieldwatch service is listening there")

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._count += 1
        client = _Client(self, reader, writer, self._count)
        self._clients.add(client)
        log.info("%s connected (%d now)", client.name, len(self._clients))
        try:
            await client.serve(self.engine)
        except Exception:  # one client's trouble never reaches the engine or the others
            log.exception("%s failed", client.name)
        finally:
            client.close()
            self._clients.discard(client)
            log.info("%s gone (%d left)", client.name, len(self._clients))

    async def stop(self) -> None:
        """Stop listening, disconnect every client and remove the socket file."""
        server, self._server = self._server, None
        if server is None:
            return
        server.close()
        for client in list(self._clients):
            client.close("service stopping")
        with contextlib.suppress(Exception):
            await asyncio.wait_for(server.wait_closed(), 2.0)
        with contextlib.suppress(OSError):
            # Only our own socket: a newer service may already have replaced it.
            if os.stat(self.path).st_ino == self._inode:
                os.unlink(self.path)

    async def __aenter__(self) -> Service:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()
