"""The mission queue on its own: requests merge into waiting or running missions, checks
refuse what the robot cannot do, and a mission's end is recorded once."""

from __future__ import annotations

import pytest
from test_engine_fixtures import Seam, make_seam

from core.engine import EngineSettings
from core.engine.mission_queue import MissionQueue
from core.engine.store_queue import NoHistory
from core.engine.trip import MissionRun
from core.errors import InputError


def make_queue(seam: Seam, *, keep: bool = True) -> MissionQueue:
    history = seam.store if keep else NoHistory()
    return MissionQueue(seam.live, history=history, publish=seam.publish, **seam.common())


async def test_requests_merge_into_the_waiting_mission() -> None:
    seam = make_seam()
    queue = make_queue(seam)
    assert await queue.inspect(["S1"]) == (1, [])
    assert await queue.inspect("S2", quick=True) == (1, [])  # one trip for both
    assert await queue.inspect(["S1", "S3"]) == (1, ["S1"])
    m = seam.live.missions[1]
    assert m.subfields == ["S1", "S2", "S3"] and m.quick == {"S2"}
    assert list(seam.live.queue) == [1]
    assert seam.store.named("create_mission") == [(["S1"], seam.clock.now())]
    assert seam.store.named("set_mission_subfields")[-1] == (1, ["S1", "S2", "S3"])
    queued = [e["subfields"] for e in seam.publish.kinds("mission")]
    assert queued == [["S1"], ["S1", "S2"], ["S1", "S2", "S3"]]


async def test_a_subfield_still_to_visit_merges_into_the_running_mission() -> None:
    seam = make_seam()
    queue = make_queue(seam)
    running = MissionRun(5, ["S1", "S2"], state="running")
    running.done_subfields.add("S1")
    seam.live.missions[5] = running
    seam.live.current = running
    assert await queue.inspect(["S2"]) == (5, ["S2"])
    # S1 was seen already on this trip: it needs a mission of its own.
    assert await queue.inspect(["S1"]) == (1, [])


async def test_dry_means_every_dry_subfield() -> None:
    seam = make_seam()
    queue = make_queue(seam)
    with pytest.raises(InputError, match="no subfield is dry"):
        await queue.inspect("dry")
    for sid in ("S2", "S4"):
        seam.live.subs[sid].tracker.state = "dry"
    assert await queue.inspect("dry") == (1, [])
    assert seam.live.missions[1].subfields == ["S2", "S4"]
    assert seam.live.subs["S2"].alarmed and not seam.live.subs["S1"].alarmed


@pytest.mark.parametrize(
    ("why", "error"),
    [("e-stopped", "e-stopped: reset first"), ("fault", "in fault"), ("unknown", "unknown")],
)
async def test_what_the_robot_cannot_do_is_refused(why: str, error: str) -> None:
    seam = make_seam()
    queue = make_queue(seam)
    if why == "e-stopped":
        seam.live.latch.press()
    elif why == "fault":
        seam.live.robot_state = "fault"
    with pytest.raises(InputError, match=error):
        await queue.inspect(["S9" if why == "unknown" else "S1"])
    with pytest.raises(InputError):
        await queue.return_to_dock() if why != "unknown" else await queue.inspect([])
    assert seam.live.queue == type(seam.live.queue)() and seam.store.calls == []


async def test_no_trip_to_the_dock_while_a_mission_runs() -> None:
    seam = make_seam()
    queue = make_queue(seam)
    seam.live.current = MissionRun(8, ["S1"], state="running")
    with pytest.raises(InputError, match="returns to the dock when it ends"):
        await queue.return_to_dock()
    seam.live.current = None
    assert await queue.return_to_dock() == 1
    assert seam.live.missions[1].kind == "dock" and seam.live.missions[1].subfields == []


async def test_without_a_store_missions_are_numbered_here_never_reusing_an_id() -> None:
    seam = make_seam()
    queue = make_queue(seam, keep=False)
    seam.live.missions[41] = MissionRun(41, ["S4"], state="interrupted")
    assert await queue.inspect(["S1"]) == (42, [])
    queue.cancel_queued("aborted", "test")
    assert await queue.inspect(["S1"]) == (43, [])


async def test_a_mission_ends_once_and_the_finished_are_capped() -> None:
    seam = make_seam(EngineSettings(finished_kept=2))
    queue = make_queue(seam)
    for sid in ("S1", "S2", "S3"):
        await queue.inspect([sid])
        queue.cancel_queued("aborted", "e-stop")
    m = MissionRun(9, ["S4"], state="running")
    seam.live.missions[9] = m
    seam.live.subs["S4"].raised_by = 12.0
    queue.end_mission(m, "done", None)
    queue.end_mission(m, "failed", "late")  # final already: nothing
    assert m.state == "done" and seam.live.subs["S4"].raised_by is None
    ends = [(e["id"], e["state"]) for e in seam.publish.kinds("mission") if e["state"] != "queued"]
    assert ends == [(1, "aborted"), (2, "aborted"), (3, "aborted"), (9, "finished")]
    assert [a[:3] for a in seam.store.named("set_mission_state")][-1] == (9, "done", None)
    assert sorted(seam.live.missions) == [3, 9] and list(seam.live.finished) == [3, 9]


async def test_a_mission_asked_for_while_estopped_never_waits_in_the_queue() -> None:
    seam = make_seam()
    queue = make_queue(seam)
    real = seam.store.create_mission

    def create_then_estop(subfields: object, time: float | None = None, state: str = "") -> int:
        seam.live.latch.press()  # the e-stop lands while the store writes the mission
        return real(subfields, time)

    seam.store.create_mission = create_then_estop  # type: ignore[method-assign]
    mid, _ = await queue.enqueue(["S1"], quick=None)
    assert mid == 1 and seam.live.missions[1].state == "aborted"
    assert not seam.live.queue
