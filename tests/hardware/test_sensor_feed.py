"""XBeeSensorFeed against the coordinator twin over a real pty: modes, faults, unplug, async."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator

import pytest
from waiting import wait_for

from core.errors import InputError
from core.sensors import SensorSample, SensorSpec, convert, find_spec
from hardware.sensor_feed import XBeeSensorFeed
from hardware.serialport import PortError
from hardware.sim.xbee_twin import SimRouter, XBeeCoordinatorTwin
from hardware.xbee import encode_frame
from hardware.xbee_frames import ReceivePacket

ROUTERS = (
    SimRouter("0013A20040522BAA", 0x7D84, "S1", ("AD1",)),
    SimRouter("0013A2004052C0DE", 0x1234, "S2", ("AD0", "AD2"), rssi_dbm=-61),
)
# Ground truth the twin samples: a distinct pin voltage per node and channel.
TRUTH = {("S1", "AD1"): 0.512, ("S2", "AD0"): 0.250, ("S2", "AD2"): 1.100}
ADDR = {"S1": "0013A20040522BAA", "S2": "0013A2004052C0DE"}
LSB = 1.2 / 1023


def source(node: str, channel: str, t: float) -> float:
    return TRUTH[(node, channel)]


MODES = [("api1", 1, False), ("api2", 2, False), ("text", 0, False), ("text", 0, True)]


@pytest.fixture
def twin_feed(
    request: pytest.FixtureRequest,
) -> Iterator[tuple[XBeeCoordinatorTwin, XBeeSensorFeed]]:
    mode, api_mode, text_volts = request.param
    with XBeeCoordinatorTwin(
        ROUTERS, api_mode=api_mode, interval_s=0, source=source, text_volts=text_volts
    ) as twin:
        feed = XBeeSensorFeed(twin.port, mode, backoff=(0.05, 0.2), timeout_s=0.05)
        with feed:
            yield twin, feed


def take(feed: XBeeSensorFeed, n: int, timeout_s: float = 3.0) -> list[SensorSample]:
    out = []
    for _ in range(n):
        sample = feed.get(timeout_s)
        assert sample is not None, f"only {len(out)} of {n} samples arrived"
        out.append(sample)
    return out


def by_key(samples: list[SensorSample]) -> dict[tuple[str, str], SensorSample]:
    return {(s.node, s.channel): s for s in samples}


@pytest.mark.parametrize("twin_feed", MODES, indirect=True, ids=[m[0] + str(m[2]) for m in MODES])
def test_samples_arrive_with_the_twins_ground_truth(
    twin_feed: tuple[XBeeCoordinatorTwin, XBeeSensorFeed],
) -> None:
    twin, feed = twin_feed
    twin.send_samples()
    got = by_key(take(feed, 3))
    text = feed.mode == "text"
    for (node, channel), volts in TRUTH.items():
        sample = got[(node if text else ADDR[node], channel)]
        # Quantised by a 10-bit ADC of 1.2 V, unless the node sent volts as text (3 decimals).
        assert sample.volts == pytest.approx(volts, abs=LSB / 2 if not twin.text_volts else 5e-4)
        if twin.text_volts:
            assert sample.raw is None
        else:
            assert sample.raw == round(volts / 1.2 * 1023)
        assert sample.supply_v == (None if text else pytest.approx(3.3))
    assert feed.stats.samples == 3 and feed.stats.bad_frames == 0


@pytest.mark.parametrize("twin_feed", MODES[:2], indirect=True, ids=["api1", "api2"])
def test_garbage_and_corrupt_frames_are_dropped_and_counted(
    twin_feed: tuple[XBeeCoordinatorTwin, XBeeSensorFeed],
) -> None:
    twin, feed = twin_feed
    twin.inject_garbage(b"\x00\xff noise \x13\x11")
    twin.corrupt_next(2)  # both of S1's and S2's next frames
    twin.send_samples()
    twin.inject_garbage(b"\x55" * 7)
    twin.send_samples()
    got = take(feed, 3)
    assert {(s.node, s.channel) for s in got} == {(ADDR[n], c) for n, c in TRUTH}
    assert feed.get(0.3) is None  # nothing from the corrupt frames
    stats = feed.stats
    assert stats.bad_frames == 2
    assert stats.dropped_bytes >= 14 + 7


@pytest.mark.parametrize("twin_feed", MODES[2:3], indirect=True, ids=["text"])
def test_text_mode_counts_bad_lines(twin_feed: tuple[XBeeCoordinatorTwin, XBeeSensorFeed]) -> None:
    twin, feed = twin_feed
    twin.inject_garbage(b"S9 lots\r\n\r\n# a comment\r\nS7 AD3 17\r\n")
    sample = take(feed, 1)[0]
    assert (sample.node, sample.channel, sample.raw) == ("S7", "AD3", 17)
    assert feed.stats.bad_lines == 1


def test_text_counts_are_converted_with_their_sensors_adc() -> None:
    # S7 has a 12-bit ADC with a 2.5 V reference; S8 is in no spec: the XBee's 10 bits.
    s7 = SensorSpec(subfield="S1", node="S7", adc_bits=12, vref_v=2.5, divider=2.0)
    with XBeeCoordinatorTwin(ROUTERS, api_mode=0, interval_s=0, source=source) as twin:
        feed = XBeeSensorFeed(twin.port, "text", specs=[s7], backoff=(0.05, 0.2), timeout_s=0.05)
        with feed:
            twin.inject_garbage(b"S7 AD1 3000\r\nS8 AD1 3000\r\nS8 AD1 1000\r\ns7 AD1 4095\r\n")
            a, b, c = take(feed, 3)
            assert feed.get(0.2) is None
            stats = feed.stats
    assert (a.node, a.raw) == ("S7", 3000)
    assert a.volts == pytest.approx(3000 * 2.5 / 4095)
    # The same volts as core's conversion of the sample with the spec: one path.
    assert convert(a, s7).pin_v == a.volts and convert(a, s7).state != "fault"
    assert (b.node, b.raw, b.volts) == ("S8", 1000, pytest.approx(1000 * 1.2 / 1023))
    assert (c.node, c.raw, c.volts) == ("s7", 4095, pytest.approx(2.5))
    assert stats.bad_lines == 1  # S8's 3000: more than a 10-bit ADC can give


@pytest.mark.parametrize("twin_feed", MODES[:2], indirect=True, ids=["api1", "api2"])
def test_text_from_a_transparent_router_in_a_receive_packet(
    twin_feed: tuple[XBeeCoordinatorTwin, XBeeSensorFeed],
) -> None:
    twin, feed = twin_feed
    twin.send_frame(
        ReceivePacket(0x0013A20040522BAA, 0x7D84, 0x01, b"612\r\nS5 AD2 0.5V\r\n").build()
    )
    a, b = take(feed, 2)
    assert (a.node, a.channel, a.raw) == ("0013A20040522BAA", "AD1", 612)
    assert a.volts == pytest.approx(612 * 1.2 / 1023)
    assert (b.node, b.channel, b.raw, b.volts) == ("S5", "AD2", None, 0.5)


@pytest.mark.parametrize("twin_feed", MODES[:2], indirect=True, ids=["api1", "api2"])
def test_malformed_sample_frame_is_counted_not_fatal(
    twin_feed: tuple[XBeeCoordinatorTwin, XBeeSensorFeed],
) -> None:
    twin, feed = twin_feed
    twin.send_frame(bytes.fromhex("92 0013A20040522BAA 7D84 01 01 0000 02 02"))  # AD1 cut
    twin.send_samples()
    assert len(take(feed, 3)) == 3
    assert feed.stats.malformed == 1


@pytest.mark.parametrize("mode,api_mode", [("api1", 1), ("api2", 2), ("text", 0)])
def test_unplug_and_replug(mode: str, api_mode: int) -> None:
    states: list[str] = []
    down, up_again = threading.Event(), threading.Event()

    def on_link(state: str) -> None:
        states.append(state)
        if state == "down":
            down.set()
        elif down.is_set():
            up_again.set()

    twin = XBeeCoordinatorTwin(ROUTERS, api_mode=api_mode, interval_s=0, source=source)
    feed = XBeeSensorFeed(
        twin.port,
        mode,
        on_link=on_link,
        backoff=(0.05, 0.2),
        timeout_s=0.05,
        # No queries of our own on the line: only the half frame can cause a bad frame.
        resolve_names=False,
        rssi_every_s=None,
    )
    with twin, feed:
        twin.send_samples()
        take(feed, 3)
        # Half a frame (or line) is on the wire when the cable is pulled.
        if api_mode:
            half = encode_frame(
                bytes.fromhex("92 0013A20040522BAA 7D84 01 01 0000 02 0200"),
                escaped=api_mode == 2,
            )
            twin.inject_garbage(half[:9])
        else:
            twin.inject_garbage(b"S1 10")
        assert feed.get(0.2) is None
        twin.unplug()
        assert down.wait(3), "the feed did not notice the unplug"
        assert feed.link_state == "down"
        twin.replug()
        assert up_again.wait(5), "the feed did not reconnect"
        twin.send_samples()
        got = by_key(take(feed, 3))
        s1 = got[("S1" if mode == "text" else ADDR["S1"], "AD1")]
        assert s1.raw == round(0.512 / 1.2 * 1023)  # not glued to the half frame
        assert feed.get(0.2) is None
        # The half frame was forgotten with the old port, not blamed on the new one.
        assert feed.stats.bad_frames == 0 and feed.stats.bad_lines == 0
    assert states[:3] == ["up", "down", "up"]


@pytest.mark.parametrize("twin_feed", MODES[1:2], indirect=True, ids=["api2"])
def test_silence_yields_nothing_and_keeps_the_link(
    twin_feed: tuple[XBeeCoordinatorTwin, XBeeSensorFeed],
) -> None:
    twin, feed = twin_feed
    twin.silence()
    twin.send_samples()  # the radio is hung: this round is never sent
    assert feed.get(0.5) is None
    assert twin.samples_sent == 0
    twin.silence(False)
    twin.send_samples()
    assert len(take(feed, 3)) == 3
    assert feed.link_state == "up"


@pytest.mark.parametrize("twin_feed", MODES[:2], indirect=True, ids=["api1", "api2"])
def test_transmit_request_reaches_the_node_and_reports_status(
    twin_feed: tuple[XBeeCoordinatorTwin, XBeeSensorFeed],
) -> None:
    twin, feed = twin_feed
    fid = feed.send_transmit_request(ADDR["S1"], b"S1 confirmed 14.2%\x7e\x11")
    status = feed.wait_transmit_status(fid, 3)
    assert status is not None and status.delivered and status.addr16 == 0x7D84
    assert twin.transmissions == [(ADDR["S1"], b"S1 confirmed 14.2%\x7e\x11")]
    fid = feed.send_transmit_request("0013A200DEADBEEF", b"x")
    status = feed.wait_transmit_status(fid, 3)
    assert status is not None and not status.delivered and status.delivery_status == 0x24
    with pytest.raises(InputError):
        feed.send_transmit_request("not-an-address", b"x")


@pytest.mark.parametrize("twin_feed", MODES[:1], indirect=True, ids=["api1"])
def test_local_at_command_round_trip(twin_feed: tuple[XBeeCoordinatorTwin, XBeeSensorFeed]) -> None:
    _, feed = twin_feed
    reply = feed.wait_at_response(feed.send_at("NI"), 3)
    assert reply is not None and reply.status == 0 and reply.data == b"FIELD-COORD"


@pytest.mark.parametrize("twin_feed", MODES[1:2], indirect=True, ids=["api2"])
async def test_async_samples_come_on_the_loop(
    twin_feed: tuple[XBeeCoordinatorTwin, XBeeSensorFeed],
) -> None:
    twin, feed = twin_feed
    loop_thread = threading.get_ident()
    got = []

    async def consume() -> None:
        async for sample in feed.samples():
            assert threading.get_ident() == loop_thread
            got.append(sample)
            if len(got) == 6:
                return

    task = asyncio.create_task(consume())
    await asyncio.sleep(0)
    twin.send_samples()
    twin.send_samples()
    await asyncio.wait_for(task, 5)
    assert {(s.node, s.channel) for s in got} == {(ADDR[n], c) for n, c in TRUTH}


async def test_close_ends_async_iteration() -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=1, interval_s=0, source=source) as twin:
        feed = XBeeSensorFeed(twin.port, "api1", timeout_s=0.05).start()

        async def consume() -> int:
            return len([s async for s in feed.samples()])

        task = asyncio.create_task(consume())
        await asyncio.sleep(0.05)
        await asyncio.to_thread(feed.close)
        assert await asyncio.wait_for(task, 5) == 0


def test_close_ends_the_sync_iterator() -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=2, interval_s=0, source=source) as twin:
        feed = XBeeSensorFeed(twin.port, "api2", timeout_s=0.05).start()
        twin.send_samples()
        first = next(feed.iter_samples(idle_timeout_s=3))
        assert first.channel in ("AD0", "AD1", "AD2")
        wait_for(lambda: feed.stats.samples == 3, 3.0)
        feed.close()
        rest = list(feed.iter_samples())
        assert len(rest) == 2  # what was already queued, then the end


def test_injected_clock_stamps_samples() -> None:
    ticks = iter(range(100, 200))
    twin = XBeeCoordinatorTwin(ROUTERS, api_mode=1, interval_s=0, source=source)
    feed = XBeeSensorFeed(twin.port, "api1", clock=lambda: float(next(ticks)))
    with twin, feed:
        twin.send_samples()
        times = sorted(s.time_s for s in take(feed, 3))
    # One frame per router: S2's two channels share their frame's arrival time.
    assert times[0] >= 100 and len(set(times)) == 2


def test_missing_port_is_a_one_line_input_error(tmp_path) -> None:
    with pytest.raises(PortError, match="no such serial port") as info:
        XBeeSensorFeed(str(tmp_path / "ttyUSB9"), "api2").start()
    assert isinstance(info.value, InputError) and "\n" not in str(info.value)


def test_unknown_mode_is_refused() -> None:
    with pytest.raises(InputError, match="api1, api2, text"):
        XBeeSensorFeed("/dev/null", "api3")


def test_service_may_start_before_the_radio_is_plugged(tmp_path) -> None:
    ups = threading.Event()
    twin = XBeeCoordinatorTwin(
        ROUTERS, api_mode=1, interval_s=0, source=source, link_dir=str(tmp_path)
    )
    feed = XBeeSensorFeed(
        twin.port,
        "api1",
        on_link=lambda s: ups.set() if s == "up" else None,
        backoff=(0.05, 0.1),
        timeout_s=0.05,
    )
    with feed.start(connect=False) as f:
        assert f.link_state == "down"
        with twin:
            assert ups.wait(5)
            twin.send_samples()
            assert len(take(f, 3)) == 3


@pytest.mark.parametrize("twin_feed", MODES[:2], indirect=True, ids=["api1", "api2"])
def test_node_names_come_from_node_discovery_before_any_sample(
    twin_feed: tuple[XBeeCoordinatorTwin, XBeeSensorFeed],
) -> None:
    twin, feed = twin_feed
    # No sample yet: the names come from the coordinator's ND answer, so even the first
    # sample of a node configured by its NI finds its sensor.
    wait_for(lambda: len(feed.node_names) == 2, 3.0)
    assert feed.node_names == {ADDR["S1"]: "S1", ADDR["S2"]: "S2"}
    assert [c.command for c in twin.at_log] == ["ND"]
    twin.send_samples()
    first = take(feed, 3)
    spec = SensorSpec(subfield="S2", node="S2", channel="AD2")  # by name, not address
    assert [find_spec(s, [spec], feed.node_names) for s in first].count(spec) == 1
    wait_for(lambda: len(feed.node_rssi) == 2, 3.0)
    # Each node is asked for its RSSI only; nobody for a name ND already gave.
    assert sorted(twin.remote_log) == sorted([(ADDR["S1"], "DB"), (ADDR["S2"], "DB")])


@pytest.mark.parametrize("mode", ["api1", "api2"])
def test_nodes_the_discovery_missed_are_asked_their_names(mode: str) -> None:
    with XBeeCoordinatorTwin(ROUTERS, api_mode=int(mode[-1]), interval_s=0, source=source) as twin:
        twin.silence()  # a radio that misses the ND (busy, or its nodes joined later)
        with XBeeSensorFeed(twin.port, mode, backoff=(0.05, 0.2), timeout_s=0.05) as feed:
            threading.Event().wait(0.3)
            twin.silence(False)
            twin.send_samples()
            first = take(feed, 3)
            assert all(s.rssi_dbm is None for s in first)  # not asked yet
            wait_for(lambda: len(feed.node_names) == 2 and len(feed.node_rssi) == 2, 3.0)
            assert feed.node_names == {ADDR["S1"]: "S1", ADDR["S2"]: "S2"}
            assert feed.node_rssi == {ADDR["S1"]: -48.0, ADDR["S2"]: -61.0}
            twin.send_samples()
            later = take(feed, 3)
    assert {(s.node, s.rssi_dbm) for s in later} == {(ADDR["S1"], -48.0), (ADDR["S2"], -61.0)}
    assert sorted(twin.remote_log) == sorted(
        [(ADDR["S1"], "NI"), (ADDR["S1"], "DB"), (ADDR["S2"], "NI"), (ADDR["S2"], "DB")]
    )  # once each: names are asked once, RSSI at most once a minute
