"""The monitor on its own: samples -> readings -> one stored batch -> alarms -> dispatch requests,
with a recording store and a recorded `enqueue` in place of the mission queue."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest
from test_engine_fixtures import FakeFeed, Seam, make_seam, pin_volts_for, sample, specs

from core.engine import EngineSettings
from core.engine.monitor import Monitor
from core.engine.trip import MissionRun
from core.sensors import AlarmPolicy, SensorSample, SensorSpec

POLICY = AlarmPolicy(threshold_pct=20.0, hysteresis_pct=3.0, debounce=3, max_age_s=120.0)


class Enqueued:
    """Stands in for `MissionQueue.enqueue`: records each request."""

    def __init__(self) -> None:
        self.calls: list[tuple[list[str], Any]] = []

    async def __call__(self, wanted: Any, *, quick: Any) -> tuple[int | None, list[str]]:
        self.calls.append((list(wanted), quick))
        return len(self.calls), []


def make_monitor(
    seam: Seam,
    *,
    feed: FakeFeed | None = None,
    stored: bool = True,
    sensors: tuple[SensorSpec, ...] | None = None,
) -> tuple[Monitor, Enqueued]:
    enqueue = Enqueued()
    monitor = Monitor(
        seam.live,
        specs=specs() if sensors is None else sensors,
        status=seam.status,
        publish=seam.publish,
        store=seam.store if stored else None,
        enqueue=enqueue,
        feed=feed,
        **seam.common(),
    )
    return monitor, enqueue


def seam_with(**settings: Any) -> Seam:
    return make_seam(EngineSettings(alarm=POLICY, **settings))


async def test_a_sample_is_converted_stored_then_published() -> None:
    seam = seam_with()
    monitor, _ = make_monitor(seam)
    spec = specs()[1]  # S2's sensor
    monitor.accept(sample(spec, 35.0, t=5.0))
    assert monitor.readings_total == 1
    assert seam.publish.kinds("reading") == []  # not before the batch is stored
    await monitor.flush()
    ((readings, alarms, events),) = seam.store.named("add_batch")
    assert [r.subfield for r in readings] == ["S2"]
    # The first reading takes the subfield out of `unknown`: that change is in the same commit.
    assert [(a.previous, a.state) for a in alarms] == [("unknown", "ok")]
    assert [kind for kind, _, _ in events] == ["alarm"]
    (msg,) = seam.publish.kinds("reading")
    assert msg["subfield"] == "S2" and msg["vwc_pct"] == pytest.approx(35.0, abs=0.1)
    # Stamped by the engine's clock on arrival, not the sample's own time.
    assert readings[0].time_s == seam.clock.now() != 5.0
    assert seam.live.subs["S2"].sensor_v == pytest.approx(pin_volts_for(35.0, spec) * spec.divider)
    assert len(seam.live.subs["S2"].history) == 1


async def test_without_a_store_readings_are_published_all_the_same() -> None:
    seam = seam_with()
    monitor, _ = make_monitor(seam, stored=False)
    monitor.accept(sample(specs()[0], 30.0))
    await monitor.flush()
    assert seam.store.calls == [] and len(seam.publish.kinds("reading")) == 1


async def test_an_unknown_sensor_is_one_fault_and_no_reading() -> None:
    seam = seam_with()
    monitor, _ = make_monitor(seam)
    stray = SensorSample("0013A200DEADBEEF", "AD1", None, 1.0, 0.0)
    monitor.accept(stray)
    monitor.accept(stray)
    await monitor.flush()
    (fault,) = seam.publish.kinds("fault")
    assert fault["source"] == "sensors" and "0013A200DEADBEEF" in fault["message"]
    assert monitor.readings_total == 0 and seam.store.calls == []


async def test_a_node_named_by_its_ni_is_matched_through_the_feeds_names() -> None:
    seam = seam_with()
    feed = FakeFeed()
    spec = replace(specs()[2], node="BED-3")  # S3's sensor configured by NI name
    monitor, _ = make_monitor(seam, feed=feed, sensors=(spec,))
    address = "0013A20012345678"
    monitor.accept(SensorSample(address, "AD1", None, pin_volts_for(12.0, spec), 0.0))
    assert monitor.readings_total == 0  # the feed has not learnt the name yet
    feed.node_names[address] = "bed-3"
    monitor.accept(SensorSample(address, "AD1", None, pin_volts_for(12.0, spec), 0.0))
    await monitor.flush()
    (msg,) = seam.publish.kinds("reading")
    assert msg["subfield"] == "S3" and msg["vwc_pct"] == pytest.approx(12.0, abs=0.1)


async def test_batches_hold_at_most_batch_max_readings() -> None:
    seam = seam_with(batch_max=2)
    monitor, _ = make_monitor(seam)
    for _ in range(5):
        monitor.accept(sample(specs()[1], 40.0))
    await monitor.flush_all()
    assert [len(args[0]) for args in seam.store.named("add_batch")] == [2, 2, 1]
    assert len(seam.publish.kinds("reading")) == 5


async def test_three_dry_readings_raise_one_alarm_stored_with_its_batch_and_one_dispatch() -> None:
    seam = seam_with()
    monitor, enqueue = make_monitor(seam)
    for _ in range(4):
        monitor.accept(sample(specs()[0], 10.0))
    await monitor.flush()
    ((readings, alarms, events),) = seam.store.named("add_batch")
    assert [r.state for r in readings] == ["ok", "ok", "dry", "dry"]  # debounce 3
    assert [a.state for a in alarms] == ["ok", "dry"]
    assert [kind for kind, _, _ in events] == ["alarm", "alarm"]
    alarm = seam.publish.kinds("alarm")[-1]
    assert alarm["subfield"] == "S1" and alarm["state"] == "dry"
    # Stored in the batch's commit, so not again through the event log.
    assert seam.publish.stored[seam.publish.messages.index(alarm)] is False
    assert enqueue.calls == [(["S1"], None)]  # the fourth dry reading asks for nothing more
    assert seam.live.subs["S1"].raised_by == pytest.approx(10.0, abs=0.1)


@pytest.mark.parametrize("why", ["auto off", "e-stopped", "robot fault", "already queued"])
async def test_a_dry_subfield_is_not_dispatched_when(why: str) -> None:
    seam = seam_with()
    monitor, enqueue = make_monitor(seam)
    if why == "auto off":
        seam.live.auto = False
    elif why == "e-stopped":
        seam.live.latch.press()
    elif why == "robot fault":
        seam.live.robot_state = "fault"
    else:
        seam.live.missions[7] = MissionRun(7, ["S1"])
        seam.live.queue.append(7)
    for _ in range(3):
        monitor.accept(sample(specs()[0], 10.0))
    await monitor.flush()
    assert seam.publish.kinds("alarm")[-1]["state"] == "dry"
    assert enqueue.calls == []


async def test_in_a_cooldown_only_a_real_fall_dispatches_again() -> None:
    seam = seam_with(refall_margin_pct=5.0)
    monitor, enqueue = make_monitor(seam)
    sub = seam.live.subs["S1"]
    sub.cooldown_until = seam.clock.now() + 3600.0
    sub.cooldown_ref = 15.0  # the false alarm was raised at 15 %
    for _ in range(3):
        monitor.accept(sample(specs()[0], 12.0))  # dry, but not 5 points below 15
    await monitor.flush()
    assert enqueue.calls == []
    monitor.accept(sample(specs()[0], 9.0))
    await monitor.flush()
    assert enqueue.calls == [(["S1"], None)]
    assert sub.cooldown_until is None


async def test_a_wet_alarm_rearms_dispatch() -> None:
    seam = seam_with()
    monitor, enqueue = make_monitor(seam)
    for vwc in (10.0,) * 3 + (40.0,) * 3 + (10.0,) * 3:
        monitor.accept(sample(specs()[0], vwc))
        await monitor.flush()
    assert [a["state"] for a in seam.publish.kinds("alarm")] == ["ok", "dry", "ok", "dry"]
    assert enqueue.calls == [(["S1"], None), (["S1"], None)]
