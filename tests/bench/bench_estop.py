"""Benchmark: e-stop call to the first stop byte on the wire, in four conditions (issue 9).

The engine drives a real FirebirdDriver over a real pty to the robot twin. "On the wire" is
the moment the stop frame's `os.write` to the port returns (a tap on the serial link's
writes, which it makes under one lock, so their order is the wire's). Conditions: idle;
128 `refresh_map` holding every worker of the default thread pool; the robot link flooded
by three other writers against a slow radio; 32 commands queued ahead of the e-stop on the
same control-socket connection. The reference, in the same condition and run, is a bare
`SerialLink.write` of the same frame from the loop: what a stop costs without its own path.
Target: max < 50 ms in every condition. Medians and maxima of TRIALS.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import statistics
import tempfile
import threading
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

import pytest

from console.service import Service, encode
from core.engine import Engine
from core.errors import DeviceError
from core.grid import Pose
from core.robot import RobotSpec
from hardware import serialport
from hardware.firebird import FirebirdDriver
from hardware.firebird_async import AsyncFirebird
from hardware.firebird_wire import stop_frame
from hardware.serialport import SerialLink
from hardware.sim.firebird_twin import FirebirdTwin
from hardware.sim.world import SimWorld

TRIALS = 15
TARGET_MS = 50.0
START = Pose(500.0, 500.0, 0.0)


class _Tap:
    """`os` as the serial link sees it; records when each stop frame went out."""

    def __init__(self, frame: bytes) -> None:
        self.frame = frame
        self.stops: list[float] = []

    def write(self, fd: int, data: bytes | memoryview) -> int:
        n = os.write(fd, data)
        if bytes(data[:n]) == self.frame:
            self.stops.append(time.perf_counter())
        return n

    def __getattr__(self, name: str) -> object:
        return getattr(os, name)

    def first_after(self, t0: float) -> float:
        return next(t for t in self.stops if t >= t0)


class Rig:
    def __init__(self, protocol: str, monkeypatch: pytest.MonkeyPatch) -> None:
        self.spec = RobotSpec(protocol=protocol, ack_timeout_s=0.3)
        self.twin = FirebirdTwin(protocol, spec=self.spec, start_pose=START).start()
        self.link = SerialLink(self.twin.port, timeout_s=0.02)
        self.driver = FirebirdDriver(self.link, self.spec, start_pose=START)
        self.frame = stop_frame(protocol)
        self.tap = _Tap(self.frame)
        monkeypatch.setattr(serialport, "os", self.tap)
        self.gate = threading.Event()
        fmap = SimWorld().field_map

        async def slow_map():
            await asyncio.to_thread(self.gate.wait, 60.0)
            return fmap

        self.engine = Engine(
            fmap, sensors=[], robot=AsyncFirebird(self.driver), map_source=slow_map
        )

    async def estop(self) -> float:
        t0 = time.perf_counter()
        reply = await self.engine.handle({"id": 1, "cmd": "estop"})
        assert reply["ok"], reply
        return await self._until_out(t0)

    async def bare(self) -> float:
        t0 = time.perf_counter()
        with contextlib.suppress(DeviceError):  # timed out behind the flood: counted as such
            self.link.write(self.frame)
        return max(await self._until_out(t0, wait=False), time.perf_counter() - t0)

    async def _until_out(self, t0: float, wait: bool = True) -> float:
        end = time.perf_counter() + 5.0
        while not any(t >= t0 for t in self.tap.stops):
            assert wait and time.perf_counter() < end, "the stop never went out"
            await asyncio.sleep(0.0005)
        return self.tap.first_after(t0) - t0

    async def reset(self) -> None:
        while (await self.engine.handle({"cmd": "reset"}))["ok"] is False:
            await asyncio.sleep(0.05)

    def close(self) -> None:
        self.gate.set()
        self.driver.close()
        self.twin.stop()


async def _measure(
    rig: Rig, around: Callable[[], Awaitable[Callable[[], Awaitable[None]]]] | None = None
) -> tuple[list[float], list[float]]:
    ours, ref = [], []
    for _ in range(TRIALS):
        undo = await around() if around else None
        ours.append(await rig.estop())
        ref.append(await rig.bare())
        if undo is not None:
            await undo()
        await rig.reset()
    return ours, ref


def _flood(rig: Rig) -> Callable[[], Awaitable[Callable[[], Awaitable[None]]]]:
    async def start() -> Callable[[], Awaitable[None]]:
        rig.twin.faults.rx_bytes_per_s = 20_000.0
        on = threading.Event()
        on.set()
        junk = b"#" * 512 if rig.spec.protocol == "keypad" else b"# flood\n" * 64

        def flood() -> None:
            while on.is_set():
                try:
                    rig.link.write(junk)
                except DeviceError:
                    time.sleep(0.001)

        writers = [threading.Thread(target=flood, daemon=True) for _ in range(3)]
        for w in writers:
            w.start()
        await asyncio.sleep(0.3)  # the buffers fill

        async def stop() -> None:
            on.clear()
            for w in writers:
                w.join(5)
            rig.twin.faults.rx_bytes_per_s = 0.0
            await asyncio.sleep(0.3)

        return stop

    return start


def _rebuilds(rig: Rig) -> Callable[[], Awaitable[Callable[[], Awaitable[None]]]]:
    async def start() -> Callable[[], Awaitable[None]]:
        rig.gate.clear()
        tasks = [asyncio.create_task(rig.engine.handle({"cmd": "refresh_map"})) for _ in range(128)]
        await asyncio.sleep(0.1)

        async def stop() -> None:
            rig.gate.set()
            await asyncio.gather(*tasks)

        return stop

    return start


async def _queued(rig: Rig) -> tuple[list[float], list[float]]:
    """32 commands waiting on one connection, then the e-stop on the same one."""
    ours, ref = [], []
    folder = Path(tempfile.mkdtemp(prefix="fw-bench-"))
    os.chmod(folder, 0o700)
    service = await Service(rig.engine, folder / "fw.sock").start()
    try:
        reader, writer = await asyncio.open_unix_connection(str(folder / "fw.sock"))
        await reader.readline()  # the snapshot
        for _ in range(TRIALS):
            rig.gate.clear()
            queued = b"".join(encode({"id": i, "cmd": "refresh_map"}) for i in range(32))
            writer.write(queued)
            await writer.drain()
            await asyncio.sleep(0.1)
            t0 = time.perf_counter()
            writer.write(encode({"id": "stop", "cmd": "estop"}))
            await writer.drain()
            ours.append(await rig._until_out(t0))
            ref.append(await rig.bare())
            rig.gate.set()
            await asyncio.sleep(0.2)
            await rig.reset()
        writer.close()
    finally:
        await service.stop()
    return ours, ref


@pytest.mark.parametrize("protocol", ["position", "keypad"])
async def test_estop_to_the_wire(protocol: str, monkeypatch: pytest.MonkeyPatch) -> None:
    rig = Rig(protocol, monkeypatch)
    rows = []
    try:
        await rig.engine.start()
        rows.append(("idle", *await _measure(rig)))
        rows.append(("128 refresh_map in flight", *await _measure(rig, _rebuilds(rig))))
        rows.append(("robot link flooded", *await _measure(rig, _flood(rig))))
        rows.append(("32 commands queued ahead", *await _queued(rig)))
    finally:
        await rig.engine.stop()
        rig.close()
    print(f"\ne-stop call -> first stop byte on the wire, {protocol}, {TRIALS} trials (ms)")
    print("| condition | e-stop median | e-stop max | bare write median | bare write max |")
    for name, ours, ref in rows:
        print(
            f"| {name} | {statistics.median(ours) * 1e3:.2f} | {max(ours) * 1e3:.2f} "
            f"| {statistics.median(ref) * 1e3:.2f} | {max(ref) * 1e3:.2f} |"
        )
    for name, ours, _ in rows:
        assert max(ours) * 1e3 < TARGET_MS, f"{name}: max {max(ours) * 1e3:.1f} ms"
