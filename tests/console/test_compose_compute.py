"""The composition root plans on its own worker thread, not on the loop nor the store's thread."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest
from waiting import first

from console.compose import build_from_config, build_simulated
from console.engine_client import InProcessClient
from core import planner

pytestmark = pytest.mark.timeout(90)
WAIT_S = 30.0


async def test_trip_and_legs_are_planned_on_the_planning_thread(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[tuple[str, str]] = []

    def recording(name: str, fn: Any) -> Any:
        def wrapper(*args: Any, **kw: Any) -> Any:
            seen.append((name, threading.current_thread().name))
            return fn(*args, **kw)

        return wrapper

    monkeypatch.setattr(planner, "plan_trip", recording("plan_trip", planner.plan_trip))
    monkeypatch.setattr(planner, "plan_leg", recording("plan_leg", planner.plan_leg))
    system = build_simulated(50.0, tmp_path)
    await system.start()
    try:
        client = InProcessClient(system.engine)
        await client.connect()
        reply = await client.command({"id": 1, "cmd": "inspect", "subfield": "S2", "quick": True})
        assert reply["ok"], reply
        ev = await first(
            client.events(),
            lambda ev: ev["kind"] == "mission" and ev["state"] in ("started", "failed"),
            WAIT_S,
        )
        assert ev["state"] == "started", ev
        await client.command({"id": 2, "cmd": "abort"})
    finally:
        await system.close()
    names = {name for name, _ in seen}
    assert {"plan_trip", "plan_leg"} <= names
    threads = {thread for _, thread in seen}
    assert all(t.startswith("fieldwatch-plan") for t in threads), threads
    # Closed with the system: no planning thread is left behind.
    assert not any(t.name.startswith("fieldwatch-plan") for t in threading.enumerate())


async def test_refresh_map_from_an_image_is_built_off_the_loop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from test_compose import _config

    from console import compose
    from core.config import load_config

    seen: list[str] = []
    real = compose.build_field_map

    def recording(*args: Any, **kw: Any) -> Any:
        seen.append(threading.current_thread().name)
        return real(*args, **kw)

    monkeypatch.setattr(compose, "build_field_map", recording)
    config = load_config(_config(tmp_path))
    system = build_from_config(config, speed=20.0)
    await system.start()
    try:
        client = InProcessClient(system.engine)
        await client.connect()
        reply = await client.command({"id": 1, "cmd": "refresh_map"})
        assert reply["ok"] and reply["subfields"] == 5, reply
        # The first map is built while composing (no loop yet); the refresh on a worker.
        assert len(seen) == 2 and seen[1] != threading.main_thread().name, seen
        assert system.engine.field_map.free_fine is not None
    finally:
        await system.close()
