"""The control socket's safety (issue 9) with a real engine on real Unix sockets.

An e-stop is acted on as its line arrives, whatever the connection has waiting; the other
commands of a connection take effect in order, and a reset clears only the e-stops sent
before it; lines nested too deeply are answered; 200 clients at once are all answered
(64 served, the rest told why); the default socket lives in a private directory, and both
ends check who is at the other one.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
from conftest import PushFeed, StepRobot, small_map
from waiting import eventually

import console.socket_client as socket_client
from console.compose import System
from console.service import Service, default_socket_path
from console.socket_client import ServiceUnavailable, SocketClient, UntrustedSocket
from core.clock import ManualClock
from core.engine import Engine, EngineSettings
from core.errors import InputError
from core.grid import Pose, field_map_from_dict
from core.sensors import SensorSpec

pytestmark = pytest.mark.timeout(90)
WAIT_S = 10.0
"""Wall-time bound on any one wait for a line (a loaded 2-core machine)."""
ESTOP_S = 5.0
"""Wall-time bound on an e-stop's reply."""
OTHER_UID = 12345


class SlowRig:
    """A real engine whose `refresh_map` waits until the test opens the gate."""

    def __init__(self) -> None:
        self.clock = ManualClock(auto=False)  # time stands still: nothing moves on its own
        self.fmap = field_map_from_dict(small_map())
        x, y = self.fmap.cell_center_mm(self.fmap.dock)
        self.robot = StepRobot(self.clock, Pose(x, y, 90.0))
        self.gate = asyncio.Event()
        self.map_calls = 0
        self.engine = Engine(
            self.fmap,
            sensors=(SensorSpec("S1", "0013A20000000001"), SensorSpec("S2", "0013A20000000002")),
            robot=self.robot,
            feed=PushFeed(),
            clock=self.clock,
            settings=EngineSettings(auto_dispatch=False),
            map_source=self.map_source,
        )

    async def map_source(self) -> Any:
        self.map_calls += 1
        await self.gate.wait()
        return self.fmap


@pytest.fixture
async def slow(sock_dir: Path) -> AsyncIterator[tuple[SlowRig, Service]]:
    rig = SlowRig()
    await rig.engine.start()
    svc = Service(rig.engine, sock_dir / "fw.sock")
    await svc.start()
    try:
        yield rig, svc
    finally:
        rig.gate.set()
        await svc.stop()
        await rig.engine.stop()


class Raw:
    """A bare line client, so the tests see exactly what goes over the socket."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer
        self.seen: list[dict[str, Any]] = []
        """Replies read so far, in order."""

    @classmethod
    async def open(cls, path: Path) -> Raw:
        r, w = await asyncio.open_unix_connection(str(path), limit=64 << 20)
        c = cls(r, w)
        assert (await c.line())["type"] == "snapshot"
        return c

    async def line(self, timeout_s: float = WAIT_S) -> dict[str, Any]:
        async with asyncio.timeout(timeout_s):  # (wait_for can swallow a cancel on 3.11)
            data = await self.reader.readline()
        assert data, "connection closed"
        return json.loads(data)

    async def send(self, data: bytes) -> None:
        self.writer.write(data)  # one write: the service reads it as one chunk
        await self.writer.drain()

    async def reply(self, rid: Any, timeout_s: float = WAIT_S) -> dict[str, Any]:
        """The reply with id `rid` (replies before it are kept in `seen`)."""
        for m in self.seen:
            if m["id"] == rid:
                return m

        async def find() -> dict[str, Any]:
            while True:
                m = await self.line(timeout_s)
                if m.get("type") == "reply":
                    self.seen.append(m)
                    if m["id"] == rid:
                        return m

        return await asyncio.wait_for(find(), timeout_s)

    def close(self) -> None:
        self.writer.close()


def lines(*cmds: dict[str, Any]) -> bytes:
    return b"".join(json.dumps(c).encode() + b"\n" for c in cmds)


# -- e-stop on arrival ------------------------------------------------------------------------


async def test_estop_behind_32_slow_commands_is_answered_at_once(
    slow: tuple[SlowRig, Service],
) -> None:
    rig, svc = slow
    c = await Raw.open(svc.path)
    slow_cmds = [{"id": k, "cmd": "refresh_map"} for k in range(1, 33)]
    await c.send(lines(*slow_cmds))
    await eventually(lambda: rig.map_calls >= 1)  # the first one waits at the gate
    # The 33rd is one too many: refused, with its own id.
    await c.send(lines({"id": 33, "cmd": "refresh_map"}))
    refused = await c.reply(33)
    assert refused["ok"] is False and "32 commands" in refused["error"]
    # The e-stop is not: it goes to the engine at once, and its reply carries its id.
    t0 = time.monotonic()
    await c.send(lines({"id": "stop", "cmd": "estop"}))
    reply = await c.reply("stop", timeout_s=ESTOP_S)
    assert reply["ok"] is True
    assert time.monotonic() - t0 < ESTOP_S
    assert rig.engine.robot_state == "estopped" and rig.robot.estopped
    # Nothing of the 32 has been answered: they are still waiting, in order.
    assert {m["id"] for m in c.seen} == {33, "stop"}
    assert rig.map_calls == 1
    c.close()


async def test_commands_of_one_connection_take_effect_in_order(
    slow: tuple[SlowRig, Service],
) -> None:
    rig, svc = slow
    c = await Raw.open(svc.path)
    await c.send(
        lines(
            {"id": 1, "cmd": "refresh_map"},
            {"id": 2, "cmd": "ping"},
            {"id": 3, "cmd": "auto_dispatch", "on": True},
            {"id": 4, "cmd": "estop"},
        )
    )
    assert (await c.reply(4, timeout_s=ESTOP_S))["ok"] is True
    # The ping and the switch wait behind the slow refresh; the e-stop did not.
    assert [m["id"] for m in c.seen] == [4]
    assert rig.engine.auto_dispatch is False
    rig.gate.set()
    assert (await c.reply(3))["ok"] is True
    assert [m["id"] for m in c.seen] == [4, 1, 2, 3]
    assert rig.engine.auto_dispatch is True
    c.close()


async def test_estop_then_hang_up_still_stops_the_robot(service: Service, system: System) -> None:
    for _ in range(5):
        _, w = await asyncio.open_unix_connection(str(service.path), limit=64 << 20)
        w.write(lines({"id": 1, "cmd": "estop"}))
        w.close()  # gone before any reply: the e-stop must still be carried out whole
        await eventually(lambda: system.engine.robot_state == "estopped", ESTOP_S)
        c = await Raw.open(service.path)
        await c.send(lines({"id": 2, "cmd": "reset"}))
        assert (await c.reply(2))["ok"] is True
        assert system.engine.robot_state == "idle"
        c.close()


# -- reset clears only the e-stops before it --------------------------------------------------


def _robot_silent(reply: dict[str, Any]) -> bool:
    """A reset that failed only because the twin did not answer its ping in time (load)."""
    return reply["ok"] is False and "reset failed" in reply.get("error", "")


async def _trial(c: Raw, names: list[str], base: int) -> list[dict[str, Any]]:
    cmds = [{"id": base + k, "cmd": n} for k, n in enumerate(names)]
    await c.send(lines(*cmds))  # all in one write
    return [await c.reply(cmd["id"]) for cmd in cmds]


async def _assert_estopped(c: Raw, system: System, replies: list[dict[str, Any]], rid: int) -> None:
    """The e-stop holds: the engine says so, the driver is latched, motion is refused."""
    state = system.engine.robot_state
    # A reset whose ping went unanswered ends in `fault`; the latch still holds then.
    allowed = {"estopped", "fault"} if any(map(_robot_silent, replies)) else {"estopped"}
    assert state in allowed, f"the e-stop was lost: robot {state}, replies {replies}"
    assert system.robot.estopped  # the driver's latch too
    await c.send(lines({"id": rid, "cmd": "dock"}))
    assert (await c.reply(rid))["ok"] is False


async def _clear(c: Raw, system: System, rid: int) -> None:
    for attempt in range(3):
        await c.send(lines({"id": rid + attempt, "cmd": "reset"}))
        reply = await c.reply(rid + attempt)
        if not _robot_silent(reply):
            break
    assert reply["ok"] is True, reply
    assert system.engine.robot_state == "idle" and not system.robot.estopped


async def test_reset_then_estop_in_one_write_ends_estopped(
    service: Service, system: System
) -> None:
    c = await Raw.open(service.path)
    for trial in range(5):
        base = 100 * trial + 100
        replies = await _trial(c, ["reset", "estop"], base)
        assert replies[1]["ok"] is True
        await _assert_estopped(c, system, replies, base + 40)
        await _clear(c, system, base + 50)
    c.close()


async def test_estop_then_reset_in_one_write_clears(service: Service, system: System) -> None:
    c = await Raw.open(service.path)
    trials = 0
    for attempt in range(12):
        base = 100 * attempt + 100
        estop, reset = await _trial(c, ["estop", "reset"], base)
        assert estop["ok"] is True
        if _robot_silent(reset):
            await _clear(c, system, base + 50)
            continue  # the twin was too slow to answer: not this test's question, try again
        assert reset["ok"] is True, f"trial {trials}: {reset}"
        assert system.engine.robot_state == "idle", f"trial {trials}"
        assert not system.robot.estopped, f"trial {trials}: the driver is still latched"
        trials += 1
        if trials == 5:
            break
    assert trials == 5
    c.close()


async def test_estop_reset_estop_in_one_write_ends_estopped(
    service: Service, system: System
) -> None:
    c = await Raw.open(service.path)
    for trial in range(5):
        base = 100 * trial + 100
        replies = await _trial(c, ["estop", "reset", "estop"], base)
        assert replies[0]["ok"] is True and replies[2]["ok"] is True
        assert replies[1]["ok"] is False  # it met the second e-stop
        await _assert_estopped(c, system, replies, base + 40)
        await _clear(c, system, base + 50)
    c.close()


# -- malformed lines ---------------------------------------------------------------------------


async def test_deeply_nested_line_is_answered_and_the_connection_stays(service: Service) -> None:
    c = await Raw.open(service.path)
    deep = b"[" * 5000 + b"]" * 5000
    deep_obj = b'{"id": 5, "cmd": "inspect", "subfield": ' + b"[" * 5000 + b"]" * 5000 + b"}"
    await c.send(deep + b"\n" + deep_obj + b"\n" + lines({"id": 1, "cmd": "ping"}))
    pong = await c.reply(1)
    assert pong["ok"] is True
    refused = [m for m in c.seen if m["id"] is None]
    assert len(refused) == 2 and all(m["ok"] is False for m in refused)
    assert all("nested too deeply" in m["error"] for m in refused)
    assert all("\n" not in m["error"] for m in refused)
    c.close()


# -- many clients ------------------------------------------------------------------------------


async def _connect_and_read(path: Path) -> Any:
    try:
        r, w = await asyncio.open_unix_connection(str(path), limit=64 << 20)
    except OSError as exc:
        return exc
    try:
        line = await asyncio.wait_for(r.readline(), WAIT_S * 2)
        first = json.loads(line)
        if first.get("type") == "error":
            # Then the service hangs up.
            rest = await asyncio.wait_for(r.read(), WAIT_S)
            return first, rest, w
        return first, None, w
    except (OSError, TimeoutError, ValueError) as exc:
        w.close()
        return exc


async def test_200_clients_at_once_64_served_the_rest_told(system: System, sock_dir: Path) -> None:
    svc = Service(system.engine, sock_dir / "fw.sock", max_clients=64)
    await svc.start()
    writers = []
    try:
        results = await asyncio.wait_for(
            asyncio.gather(*(_connect_and_read(svc.path) for _ in range(200))), 60.0
        )
        failed = [r for r in results if isinstance(r, BaseException)]
        assert not failed, f"{len(failed)} of 200 failed: {failed[:3]}"
        writers = [r[2] for r in results]
        served = [r for r in results if r[0]["type"] == "snapshot"]
        told = [r for r in results if r[0]["type"] == "error"]
        assert len(served) == 64 and len(told) == 136
        for first, rest, _ in told:
            assert first["error"].startswith("too many clients (64): ")
            assert rest == b""  # one line, then closed
        assert svc.clients == 64 and svc.refused == 136
        # The SocketClient says so, as a service that is not available (it retries).
        with pytest.raises(ServiceUnavailable, match=r"too many clients \(64\)"):
            await SocketClient(svc.path).connect()
        # One leaves; the next one in is served.
        served[0][2].close()
        await eventually(lambda: svc.clients == 63)
        again = await _connect_and_read(svc.path)
        assert not isinstance(again, BaseException) and again[0]["type"] == "snapshot"
        writers.append(again[2])
    finally:
        for w in writers:
            w.close()
        await svc.stop()


# -- the socket file, its directory, and who is at the other end ----------------------------


@pytest.fixture
def private_root(sock_dir: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """No `$XDG_RUNTIME_DIR`, and the private directory's parent (`/tmp`) moved to a test dir."""
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setattr(socket_client, "PRIVATE_DIR_PARENT", sock_dir)
    return sock_dir


def test_default_socket_is_in_a_private_directory_by_uid(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("USER", "someone-else")  # the name is not what decides
    uid = os.geteuid()
    assert default_socket_path() == Path(f"/tmp/fieldwatch-{uid}/fieldwatch.sock")
    monkeypatch.setenv("XDG_RUNTIME_DIR", "/run/user/4242")
    assert default_socket_path() == Path("/run/user/4242/fieldwatch.sock")
    monkeypatch.setenv("XDG_RUNTIME_DIR", "relative/dir")  # not absolute: ignored
    assert default_socket_path() == Path(f"/tmp/fieldwatch-{uid}/fieldwatch.sock")


async def test_serve_makes_the_private_directory_0700(system: System, private_root: Path) -> None:
    path = default_socket_path()
    assert path.parent == private_root / f"fieldwatch-{os.geteuid()}"
    assert not path.parent.exists()
    async with Service(system.engine, path):
        st = os.lstat(path.parent)
        assert stat.S_ISDIR(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o700
        assert st.st_uid == os.geteuid()
        client = SocketClient(path)
        try:
            assert (await client.connect())["type"] == "snapshot"
        finally:
            await client.close()
    # Started again with the directory already there, as it was left.
    async with Service(system.engine, path):
        assert path.exists()


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert text and "\n" not in text
    return text


@pytest.mark.parametrize("kind", ["open", "symlink", "foreign"])
async def test_serve_refuses_a_private_directory_that_is_not_private(
    system: System, private_root: Path, kind: str
) -> None:
    d = private_root / f"fieldwatch-{os.geteuid()}"
    if kind == "open":
        d.mkdir()
        os.chmod(d, 0o777)
        expect = "mode 0777"
    elif kind == "symlink":
        real = private_root / "elsewhere"
        real.mkdir(mode=0o700)
        d.symlink_to(real)
        expect = "symlink"
    else:
        d.mkdir(mode=0o700)
        os.chown(d, OTHER_UID, OTHER_UID)
        expect = f"uid {OTHER_UID}"
    svc = Service(system.engine, default_socket_path())
    with pytest.raises(InputError) as info:
        await svc.start()
    assert expect in _one_line(info.value) and str(d) in str(info.value)
    assert not (d / "fieldwatch.sock").exists()
    # The client will not use it either.
    with pytest.raises(UntrustedSocket, match=expect):
        await SocketClient(default_socket_path()).connect()


async def test_client_refuses_a_socket_owned_by_another_user(
    system: System, sock_dir: Path
) -> None:
    path = sock_dir / "fw.sock"
    async with Service(system.engine, path):
        os.chown(path, OTHER_UID, OTHER_UID)  # as if another user had made it first
        with pytest.raises(UntrustedSocket) as info:
            await SocketClient(path).connect()
        assert f"uid {OTHER_UID}" in _one_line(info.value)
        assert isinstance(info.value, InputError)
        # wait_for_service does not sit waiting for someone else's socket to become ours.
        with pytest.raises(UntrustedSocket):
            await socket_client.wait_for_service(path, timeout_s=5.0)
    plain = sock_dir / "plain"
    plain.write_text("not a socket")
    with pytest.raises(UntrustedSocket, match="not a socket"):
        await SocketClient(plain).connect()


_IMPOSTOR = """
import os, socket, sys
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.bind(sys.argv[1])            # the file is root's ...
os.setgid({uid}); os.setuid({uid})
s.listen(4)                    # ... the listener is not
print("ready", flush=True)
while True:
    c, _ = s.accept()
    c.sendall(b'{{"type": "snapshot", "subfields": []}}\\n')
"""


async def test_client_refuses_a_listener_running_as_another_user(sock_dir: Path) -> None:
    if os.geteuid() != 0:
        pytest.skip("needs root to run a listener as another user")
    path = sock_dir / "fw.sock"
    proc = subprocess.Popen(
        [sys.executable, "-c", _IMPOSTOR.format(uid=OTHER_UID), str(path)],
        stdout=subprocess.PIPE,
    )
    try:
        assert proc.stdout is not None
        ready = await asyncio.wait_for(asyncio.to_thread(proc.stdout.readline), WAIT_S)
        assert ready.strip() == b"ready"
        assert os.lstat(path).st_uid == 0  # the file alone looks fine
        with pytest.raises(UntrustedSocket) as info:
            await SocketClient(path).connect()
        text = _one_line(info.value)
        assert f"uid {OTHER_UID}" in text and f"pid {proc.pid}" in text
    finally:
        proc.kill()
        proc.wait(timeout=WAIT_S)


async def test_client_trusts_a_system_service_in_a_root_made_directory(
    system: System, sock_dir: Path
) -> None:
    """A system service (`User=fieldwatch`, `RuntimeDirectory=`): the socket is not ours nor
    root's, but its directory is where only root makes directories, and it is the owner's."""
    if os.geteuid() != 0 or not socket_client._only_root_writes(Path("/run")):
        pytest.skip("needs root and a /run only root may write")
    run_dir = Path(tempfile.mkdtemp(prefix="fw-", dir="/run"))
    try:
        os.chmod(run_dir, 0o750)
        os.chown(run_dir, OTHER_UID, OTHER_UID)
        path = run_dir / "fw.sock"
        async with Service(system.engine, path):
            os.chown(path, OTHER_UID, OTHER_UID)
            client = SocketClient(path)
            try:
                assert (await client.connect())["type"] == "snapshot"
            finally:
                await client.close()
        # The same in a directory under /tmp (anyone may make one there): refused.
        os.chmod(sock_dir, 0o750)
        os.chown(sock_dir, OTHER_UID, OTHER_UID)
        path = sock_dir / "fw.sock"
        async with Service(system.engine, path):
            os.chown(path, OTHER_UID, OTHER_UID)
            with pytest.raises(UntrustedSocket, match=f"uid {OTHER_UID}"):
                await SocketClient(path).connect()
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)


async def test_peer_credentials_are_logged_with_steering_commands(
    service: Service, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="fieldwatch.service")
    c = await Raw.open(service.path)
    await c.send(
        lines({"id": 1, "cmd": "estop"}, {"id": 2, "cmd": "reset"}, {"id": 3, "cmd": "ping"})
    )
    await c.reply(3)
    who = f"(pid {os.getpid()}, uid {os.geteuid()})"
    messages = [r.getMessage() for r in caplog.records if r.name == "fieldwatch.service"]
    assert any(who in m and m.endswith("connected (1 now)") for m in messages), messages
    assert any(who in m and "estop (id 1)" in m for m in messages), messages
    assert any(who in m and "reset (id 2)" in m for m in messages), messages
    assert not any("ping" in m for m in messages)  # only what moves or stops the robot
    c.close()
    with contextlib.suppress(Exception):
        await c.writer.wait_closed()
