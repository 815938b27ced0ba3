"""The control socket against docs/control-protocol.md, with a real engine on the simulated field:
snapshot first, replies by id, garbage answered and survived, slow clients dropped, two
clients at once, stale and live sockets, and SocketClient's connect/events/reconnect."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import stat
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
from waiting import eventually, first, until

from console.compose import System
from console.service import Service
from console.socket_client import ServiceUnavailable, SocketClient, reconnecting
from core.errors import InputError
from core.sensors import SensorSample

pytestmark = pytest.mark.timeout(60)
WAIT_S = 10.0


class Raw:
    """A bare line client, so the tests see exactly what goes over the socket."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    @classmethod
    async def open(cls, path: Path) -> Raw:
        r, w = await asyncio.open_unix_connection(str(path), limit=64 << 20)
        return cls(r, w)

    async def line(self) -> dict[str, Any]:
        # asyncio.timeout, not wait_for: on Python 3.11 wait_for can swallow a cancel that
        # lands as its line arrives, and a cancelled reader (the consumer below) reads on.
        async with asyncio.timeout(WAIT_S):
            data = await self.reader.readline()
        assert data, "connection closed"
        return json.loads(data)

    async def send(self, data: bytes) -> None:
        self.writer.write(data)
        await self.writer.drain()

    async def replies(self, n: int) -> list[dict[str, Any]]:
        out = []
        while len(out) < n:
            m = await self.line()
            if m.get("type") == "reply":
                out.append(m)
        return out

    async def lines(self) -> AsyncIterator[dict[str, Any]]:
        while True:
            yield await self.line()

    async def until(self, pred: Any) -> dict[str, Any]:
        return await first(self.lines(), pred, WAIT_S)

    def close(self) -> None:
        self.writer.close()


# -- the protocol ------------------------------------------------------------------------------


async def test_socket_mode_and_snapshot_first(service: Service) -> None:
    st = os.stat(service.path)
    assert stat.S_ISSOCK(st.st_mode)
    assert stat.S_IMODE(st.st_mode) == 0o660
    c = await Raw.open(service.path)
    snap = await c.line()
    # The snapshot's contract fields (docs/control-protocol.md).
    assert snap["type"] == "snapshot" and snap["time"].endswith("Z")
    assert {s["id"] for s in snap["subfields"]} == {"S1", "S2", "S3", "S4", "S5"}
    for s in snap["subfields"]:
        assert {"vwc_pct", "sensor_v", "state", "age_s", "history", "alarm"} <= set(s)
        assert {"cooldown_until", "last_inspection"} <= set(s)
    robot = snap["robot"]
    assert {"state", "pose", "cell", "battery_v", "mission", "leg", "command"} <= set(robot)
    assert set(robot["pose"]) == {"x_mm", "y_mm", "heading_deg"}
    assert snap["auto_dispatch"] is False
    assert set(snap["links"]) == {"sensors", "robot"}
    assert snap["map"]["rows"] == 32 and snap["map"]["cols"] == 40
    # Then events, each a protocol event.
    ev = await c.line()
    assert ev["type"] == "event" and ev["kind"] in {
        "reading",
        "alarm",
        "mission",
        "robot",
        "inspection",
        "link",
        "fault",
        "state",
        "map",
    }
    c.close()


async def test_every_command_gets_one_reply_and_garbage_keeps_the_connection(
    service: Service, system: System
) -> None:
    c = await Raw.open(service.path)
    await c.line()
    long_line = b'{"id": 99, "cmd": "ping", "pad": "' + b"x" * (service.max_line + 10) + b'"}\n'
    await c.send(
        b'{"id": 1, "cmd": "ping"}\n'
        b"not json at all\n"
        b"\xff\xfe\xfd\n"
        b"[1, 2, 3]\n"
        b'{"id": 2, "cmd": "fly"}\n'
        b'{"id": 3}\n'
        b"\n"  # blank lines are nothing, not a command
        + long_line
        + b'{"id": "x", "cmd": "auto_dispatch", "on": true}\n'
    )
    replies = await c.replies(8)
    by_id = {r["id"]: r for r in replies if r["id"] is not None}
    anonymous = [r for r in replies if r["id"] is None]
    assert by_id[1]["ok"] is True
    assert by_id[2]["ok"] is False and "fly" in by_id[2]["error"]
    assert by_id[3]["ok"] is False
    assert by_id["x"]["ok"] is True and by_id["x"]["auto_dispatch"] is True
    assert 99 not in by_id  # the over-long line was refused whole, never half-parsed
    assert len(anonymous) == 4 and all(r["ok"] is False for r in anonymous)
    assert any("longer" in r["error"] for r in anonymous)
    # Still connected, still getting events, and the engine took the good command.
    ev = await c.until(lambda m: m.get("kind") == "state")
    assert ev["auto_dispatch"] is True and system.engine.auto_dispatch is True
    await c.send(b'{"id": 4, "cmd": "ping"}\n')
    last = (await c.replies(1))[0]
    assert last["id"] == 4 and last["ok"] is True
    c.close()


async def test_two_clients_see_the_same_events_and_only_their_own_replies(
    service: Service,
) -> None:
    a = await Raw.open(service.path)
    b = await Raw.open(service.path)
    await a.line()
    await b.line()
    await eventually(lambda: service.clients == 2)
    await a.send(b'{"id": 7, "cmd": "auto_dispatch", "on": true}\n')
    seen_a = await a.until(lambda m: m.get("kind") == "state" or m.get("type") == "reply")
    rest_a = await a.until(lambda m: m.get("kind") == "state" or m.get("type") == "reply")
    assert {seen_a.get("type"), rest_a.get("type")} == {"reply", "event"}
    seen_b = []
    while True:
        m = await b.line()
        seen_b.append(m)
        if m.get("kind") == "state":
            break
    assert m["auto_dispatch"] is True
    assert not any(x.get("type") == "reply" for x in seen_b)
    a.close()
    b.close()


def _flood(system: System, n: int, raw: int) -> None:
    spec = system.config.sensors[0]
    for _ in range(n):
        system.engine.accept(SensorSample(spec.node, spec.channel, raw, 0.0, 0.0))


async def test_slow_client_is_dropped_and_nobody_else_notices(
    system: System, sock_dir: Path
) -> None:
    # Room for the snapshot (~100 KB with the map) but not for a flood of events.
    service = Service(system.engine, sock_dir / "fw.sock", max_buffer=512 << 10, stall_s=0.5)
    await service.start()
    counts: dict[int, int] = {}
    consumer = None
    try:
        slow = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        slow.setblocking(False)
        await asyncio.get_running_loop().sock_connect(slow, str(service.path))
        good = await Raw.open(service.path)
        await good.line()
        await eventually(lambda: service.clients == 2)

        async def consume() -> None:
            while True:
                m = await good.line()
                if m.get("kind") == "reading" and m.get("raw") in (901, 902):
                    counts[m["raw"]] = counts.get(m["raw"], 0) + 1

        consumer = asyncio.create_task(consume())
        n = 4000
        _flood(system, n, 901)
        # The slow one never reads: it is cut off; the good one and the engine carry on.
        await eventually(lambda: service.clients == 1)
        _flood(system, n, 902)
        await eventually(lambda: counts.get(902) == n)
        assert counts.get(901) == n  # the good client missed nothing meanwhile
        assert any(r.startswith("not reading") for r in service.drops)
        consumer.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await consumer
        await good.send(b'{"id": 1, "cmd": "ping"}\n')
        assert (await good.replies(1))[0]["ok"] is True
        # The dropped client's socket was closed by the service.
        slow.setblocking(True)
        slow.settimeout(WAIT_S)
        with contextlib.suppress(ConnectionResetError):
            while slow.recv(1 << 16):
                pass
        slow.close()
        good.close()
    finally:
        if consumer is not None:
            consumer.cancel()
            with contextlib.suppress(BaseException):
                await consumer
        await service.stop()


async def test_clients_that_vanish_mid_line_do_not_disturb(
    service: Service, system: System
) -> None:
    for _ in range(5):
        c = await Raw.open(service.path)
        await c.send(b'{"id": 1, "cmd": "pi')  # half a command, then gone
        c.writer.transport.abort()
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(str(service.path))
    s.close()  # connected and gone before the snapshot was read
    await eventually(lambda: service.clients == 0)
    ok = await Raw.open(service.path)
    await ok.line()
    await ok.send(b'{"id": 2, "cmd": "ping"}\n')
    assert (await ok.replies(1))[0]["ok"] is True
    reading = await ok.until(lambda m: m.get("kind") == "reading")  # monitoring goes on
    assert reading["subfield"] in {"S1", "S2", "S3", "S4", "S5"}
    ok.close()


# -- the socket file ---------------------------------------------------------------------------


async def test_stale_socket_replaced_live_one_refused(system: System, sock_dir: Path) -> None:
    path = sock_dir / "fw.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(path))
    dead.close()  # a service that died leaves its socket file behind
    assert path.exists()
    first = Service(system.engine, path)
    await first.start()
    try:
        with pytest.raises(InputError, match="another fieldwatch service"):
            await Service(system.engine, path).start()
        c = await Raw.open(path)
        assert (await c.line())["type"] == "snapshot"  # the refusal did not touch it
        c.close()
    finally:
        await first.stop()
    assert not path.exists()
    plain = sock_dir / "notes.txt"
    plain.write_text("mine")
    with pytest.raises(InputError, match="not a socket"):
        await Service(system.engine, plain).start()
    assert plain.read_text() == "mine"
    with pytest.raises(InputError, match="does not exist"):
        await Service(system.engine, sock_dir / "nope" / "fw.sock").start()


# -- SocketClient ------------------------------------------------------------------------------


async def test_socket_client_connect_command_events_and_loss(
    system: System, sock_dir: Path
) -> None:
    path = sock_dir / "fw.sock"
    with pytest.raises(ServiceUnavailable, match="no fieldwatch service at"):
        await SocketClient(path).connect()
    service = Service(system.engine, path)
    await service.start()
    client = SocketClient(path)
    try:
        snap = await client.connect()
        assert snap["type"] == "snapshot"
        reply = await client.command({"id": "mine", "cmd": "auto_dispatch", "on": True})
        assert reply["type"] == "reply" and reply["id"] == "mine" and reply["ok"] is True
        bad = await client.command({"cmd": "teleport"})
        assert bad["id"] is None and bad["ok"] is False
        kinds = set()
        async for ev in client.events():
            kinds.add(ev["kind"])
            if "state" in kinds and "reading" in kinds:
                break
        await service.stop()
        # The service went away: events end, commands say so instead of raising.
        async with asyncio.timeout(WAIT_S):
            async for _ in client.events():
                pass
        assert client.lost is not None
        lost = await client.command({"id": 5, "cmd": "ping"})
        assert lost["ok"] is False and lost["id"] == 5
    finally:
        await client.close()
        await service.stop()


async def test_reconnecting_waits_for_the_service_to_come_back(
    system: System, sock_dir: Path
) -> None:
    path = sock_dir / "fw.sock"
    service = Service(system.engine, path)
    sleeps: list[float] = []

    async def fake_sleep(s: float) -> None:
        sleeps.append(s)
        if len(sleeps) == 3:
            await service.start()  # the service comes up while we wait
        await asyncio.sleep(0)

    connections = 0
    gen = reconnecting(path, backoff=(0.1, 0.4), sleep=fake_sleep)
    try:
        async for client, snap in gen:
            connections += 1
            assert snap["type"] == "snapshot" and client.connected
            if connections == 1:
                await service.stop()  # and goes away again
                async for _ in client.events():
                    pass
                sleeps.clear()
                continue
            break
    finally:
        await gen.aclose()
        await service.stop()
    assert connections == 2
    assert sleeps[:3] == [0.1, 0.2, 0.4]


async def test_console_attached_over_the_socket_comes_back_after_the_service(
    system: System, sock_dir: Path
) -> None:
    """`fieldwatch console --attach`: the real app on SocketClient, the service restarted."""
    from console.app import ConsoleOptions, FieldwatchApp

    path = sock_dir / "fw.sock"
    service = Service(system.engine, path)
    await service.start()
    app = FieldwatchApp(
        lambda: SocketClient(path),
        ConsoleOptions(target=f"attached to {path}", reconnect=True, retry_s=0.1),
    )
    try:
        async with app.run_test() as pilot:
            await until(pilot, lambda: app.connected)
            assert set(app.state.subfields) == {"S1", "S2", "S3", "S4", "S5"}
            await service.stop()
            await until(pilot, lambda: not app.connected)
            service = Service(system.engine, path)
            await service.start()
            await until(pilot, lambda: app.connected)
            # Commands go over the new connection.
            before = system.engine.auto_dispatch
            await pilot.press("t")
            await until(pilot, lambda: system.engine.auto_dispatch is not before)
            await until(pilot, lambda: app.state.auto_dispatch is not before)
    finally:
        await service.stop()
