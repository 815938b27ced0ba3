"""The XBee sensor feed: a coordinator's serial port -> SensorSample, in a reader thread."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import queue
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from dataclasses import dataclass

from core.errors import DeviceError, InputError
from core.sensors import Adc, SensorSample, SensorSpec, adc_full_scale, counts_to_volts, spec_for
from hardware.serialport import LinkDown, SerialLink
from hardware.xbee import FrameDecoder, encode_frame, parse_text_line
from hardware.xbee_frames import (
    ATCommand,
    ATResponse,
    FrameError,
    IOSampleFrame,
    ReceivePacket,
    RemoteATCommand,
    RemoteATResponse,
    TransmitRequest,
    TransmitStatus,
    format_addr64,
    parse_addr64,
    parse_frame,
)

MODES = ("api1", "api2", "text")
_MAX_LINE = 256
"""A text line longer than this without a newline is noise; it is dropped."""
_CLOSED = object()


@dataclass(frozen=True)
class FeedStats:
    """What the feed has seen on the line so far."""

    frames: int = 0
    """API frames with a valid checksum."""
    samples: int = 0
    dropped_bytes: int = 0
    bad_frames: int = 0
    """Frames with a bad checksum, impossible length or cut short."""
    malformed: int = 0
    """Frames with a good checksum whose content did not fit their type."""
    bad_lines: int = 0
    """Text lines that are not `NODE VALUE`."""
    overflow: int = 0
    """Samples dropped because nobody consumed them fast enough."""
    link: str = "down"


class XBeeSensorFeed:
    """Sensor samples from an XBee coordinator on a serial port (`core.devices.SensorFeed`).

    `mode` is how the coordinator is configured: `api1` (AP=1), `api2` (AP=2, escaped)
    or `text` (transparent mode, one `NODE VALUE` line per reading). A reader thread does
    blocking reads with timeouts; samples reach asyncio consumers of `samples()` through
    `call_soon_threadsafe`, and plain code through `iter_samples()` / `get()`. The port
    is reopened with backoff when the device goes away; `on_link('up'|'down')` says so.
    ADC counts become pin volts by `core.sensors.counts_to_volts` with the ADC of the
    sample's sensor in `specs` (the config's `[[sensors]]`: its `adc_bits`, `vref_v`), as
    `core.sensors.convert` does, or with `adc_bits`/`vref_v` (XBee S2C: 10 bits, 1.2 V)
    for a node no spec names. A text line whose count that ADC cannot give is a bad line.
    The supply reading is scaled by `supply_scale_v` volts per count (millivolts on S2C
    and XBee 3).

    In API modes the feed learns the nodes' identifiers (`resolve_names`; see
    `node_names`): each time the link comes up it asks the coordinator for a node
    discovery (local AT ND), whose answers name every node that has joined, so that even
    the first sample of a node configured by its NI finds its sensor; a node that did
    not answer is asked itself (remote AT NI) on its first sample. It asks each node for
    its RSSI at most every `rssi_every_s` seconds (remote AT DB); later samples from it
    carry `rssi_dbm`.
    """

    def __init__(
        self,
        port_url: str,
        mode: str = "api1",
        baudrate: int = 9600,
        clock: Callable[[], float] = time.monotonic,
        *,
        adc_bits: int = 10,
        vref_v: float = 1.2,
        specs: Sequence[SensorSpec] = (),
        on_link: Callable[[str], None] | None = None,
        timeout_s: float = 0.2,
        backoff: tuple[float, float] = (0.2, 5.0),
        queue_size: int = 1000,
        supply_scale_v: float = 0.001,
        resolve_names: bool = True,
        rssi_every_s: float | None = 60.0,
    ) -> None:
        if mode not in MODES:
            raise InputError(f"unknown XBee mode {mode!r}: expected one of {', '.join(MODES)}")
        self.port_url = port_url
        self.mode = mode
        self.baudrate = baudrate
        self.clock = clock
        self.adc = Adc(adc_bits, vref_v)
        """The ADC of nodes no spec names."""
        self.specs = tuple(specs)
        self.on_link = on_link
        self.timeout_s = timeout_s
        self.backoff = backoff
        self._decoder = FrameDecoder(escaped=mode == "api2")
        self._text = bytearray()
        self._link: SerialLink | None = None
        self._thread: threading.Thread | None = None
        self._closed = threading.Event()
        self._reset_pending = False
        self._link_state = "down"
        self._sync_q: queue.Queue[object] = queue.Queue(maxsize=queue_size)
        self._sinks: list[tuple[asyncio.AbstractEventLoop, asyncio.Queue[object]]] = []
        self._sinks_lock = threading.Lock()
        self._queue_size = queue_size
        self._frame_ids = itertools.cycle(range(1, 256))
        self._replies: dict[int, object] = {}
        self._replies_cv = threading.Condition()
        self._counts = {"samples": 0, "malformed": 0, "bad_lines": 0, "overflow": 0}
        self._text_dropped = 0
        self.supply_scale_v = supply_scale_v
        self.resolve_names = resolve_names
        self.rssi_every_s = rssi_every_s
        self._names: dict[str, str] = {}
        self._rssi: dict[str, float] = {}
        self._asked_name: set[str] = set()
        self._asked_rssi: dict[str, float] = {}
        self._queries: dict[int, tuple[str, str]] = {}
        """Frame id -> (node, command) of our own remote AT queries (and of our ND: node "")."""
        self._discover_pending = False

    # -- life cycle --------------------------------------------------------------------
    def start(self, *, connect: bool = True) -> XBeeSensorFeed:
        """Open the port and start reading.

        With `connect` (the default) a port that cannot be opened raises
        `hardware.serialport.PortError` (an InputError) at once; with `connect=False`
        the feed starts down and keeps trying, for a service started before the radio.
        """
        if self._thread is not None:
            return self
        self._link = SerialLink(
            self.port_url,
            self.baudrate,
            self.timeout_s,
            on_state=self._on_state,
            backoff=self.backoff,
            connect=connect,
        )
        if connect:
            self._on_state("up")
        self._thread = threading.Thread(target=self._run, name="xbee-feed", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop reading, close the port and end every consumer's iteration."""
        if self._closed.is_set():
            return
        self._closed.set()
        if self._link is not None:
            self._link.close()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self._deliver(_CLOSED)

    def __enter__(self) -> XBeeSensorFeed:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def link_state(self) -> str:
        """'up' or 'down'."""
        return self._link_state

    @property
    def node_names(self) -> dict[str, str]:
        """64-bit address -> node identifier (NI), for the nodes that answered."""
        return dict(self._names)

    @property
    def node_rssi(self) -> dict[str, float]:
        """64-bit address -> latest RSSI in dBm, for the nodes that answered."""
        return dict(self._rssi)

    @property
    def stats(self) -> FeedStats:
        d = self._decoder
        return FeedStats(
            frames=d.frames,
            samples=self._counts["samples"],
            dropped_bytes=d.dropped_bytes + self._text_dropped,
            bad_frames=d.bad_frames,
            malformed=self._counts["malformed"],
            bad_lines=self._counts["bad_lines"],
            overflow=self._counts["overflow"],
            link=self._link_state,
        )

    # -- consuming ---------------------------------------------------------------------
    async def samples(self) -> AsyncIterator[SensorSample]:
        """Samples as they arrive, until `close()`; one async consumer at a time is typical."""
        loop = asyncio.get_running_loop()
        q: asyncio.Queue[object] = asyncio.Queue()
        with self._sinks_lock:
            # Whatever arrived before anyone listened comes first.
            while True:
                try:
                    q.put_nowait(self._sync_q.get_nowait())
                except queue.Empty:
                    break
            if self._closed.is_set():
                q.put_nowait(_CLOSED)
            self._sinks.append((loop, q))
        try:
            while True:
                item = await q.get()
                if item is _CLOSED:
                    return
                assert isinstance(item, SensorSample)
                yield item
        finally:
            with self._sinks_lock:
                self._sinks = [s for s in self._sinks if s[1] is not q]

    def get(self, timeout_s: float | None = None) -> SensorSample | None:
        """The next sample, or None after `timeout_s` or once closed."""
        if self._closed.is_set() and self._sync_q.empty():
            return None
        try:
            item = self._sync_q.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if item is _CLOSED:
            self._sync_q.put_nowait(_CLOSED)  # keep later calls ending too
            return None
        assert isinstance(item, SensorSample)
        return item

    def iter_samples(self, idle_timeout_s: float | None = None) -> Iterator[SensorSample]:
        """Samples for plain code (the CLI); ends when closed or after `idle_timeout_s` idle."""
        idle = 0.0
        while not self._closed.is_set() or not self._sync_q.empty():
            # Short waits keep Ctrl-C responsive in the main thread.
            sample = self.get(0.2)
            if sample is not None:
                idle = 0.0
                yield sample
                continue
            if self._closed.is_set():
                return
            idle += 0.2
            if idle_timeout_s is not None and idle >= idle_timeout_s:
                return

    # -- sending -----------------------------------------------------------------------
    def send_transmit_request(self, addr64: str, payload: bytes) -> int:
        """Send `payload` to the node at `addr64` (16 hex digits); returns the frame id.

        In text mode the payload is written as is: a transparent coordinator sends it to
        its DH/DL destination. `wait_transmit_status(frame_id)` gives the outcome.
        """
        if self.mode == "text":
            self._write(payload)
            return 0
        try:
            dest = parse_addr64(addr64)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        frame_id = next(self._frame_ids)
        with self._replies_cv:
            self._replies.pop(frame_id, None)
        self._send(TransmitRequest(frame_id, dest, bytes(payload)).build())
        return frame_id

    def send_at(self, command: str, parameter: bytes = b"", *, queued: bool = False) -> int:
        """Send a local AT command (API modes only); returns the frame id to wait on."""
        if self.mode == "text":
            raise DeviceError("AT command frames need the coordinator in API mode")
        frame_id = next(self._frame_ids)
        with self._replies_cv:
            self._replies.pop(frame_id, None)
        self._send(ATCommand(frame_id, command, parameter, queued).build())
        return frame_id

    def wait_transmit_status(self, frame_id: int, timeout_s: float) -> TransmitStatus | None:
        reply = self._wait_reply(frame_id, timeout_s)
        return reply if isinstance(reply, TransmitStatus) else None

    def wait_at_response(self, frame_id: int, timeout_s: float) -> ATResponse | None:
        reply = self._wait_reply(frame_id, timeout_s)
        return reply if isinstance(reply, ATResponse) else None

    def _wait_reply(self, frame_id: int, timeout_s: float) -> object | None:
        with self._replies_cv:
            self._replies_cv.wait_for(lambda: frame_id in self._replies, timeout=timeout_s)
            return self._replies.pop(frame_id, None)

    def _send(self, frame_data: bytes) -> None:
        self._write(encode_frame(frame_data, escaped=self.mode == "api2"))

    def _write(self, raw: bytes) -> None:
        if self._link is None:
            raise DeviceError(f"{self.port_url}: sensor feed not started")
        try:
            self._link.write(raw)
        except LinkDown as exc:
            raise DeviceError(str(exc)) from None

    # -- the reader thread -------------------------------------------------------------
    def _on_state(self, state: str) -> None:
        if state == "closed" or state == self._link_state:
            return
        self._link_state = state
        if state == "up" and self.resolve_names and self.mode != "text":
            # Sent by the reader thread: this may run inside the link's own write.
            self._discover_pending = True
        if state == "down":
            # Bytes of a frame cut by the unplug must not join the next port's bytes.
            self._reset_pending = True
        if self.on_link is not None:
            with contextlib.suppress(Exception):
                self.on_link(state)

    def _run(self) -> None:
        link = self._link
        assert link is not None
        while not self._closed.is_set():
            if self._discover_pending:
                self._discover_pending = False
                self._discover()
            try:
                data = link.read_available()
            except LinkDown:
                break
            if self._reset_pending:
                self._reset_pending = False
                self._decoder.reset()
                self._text_dropped += len(self._text)
                self._text.clear()
            if not data:
                continue
            if self.mode == "text":
                self._feed_text(data)
            else:
                for frame_data in self._decoder.feed(data):
                    self._on_frame(frame_data)

    def _on_frame(self, data: bytes) -> None:
        try:
            frame = parse_frame(data)
        except FrameError:
            self._counts["malformed"] += 1
            return
        if isinstance(frame, IOSampleFrame):
            now = self.clock()
            node = frame.node
            supply = frame.supply * self.supply_scale_v if frame.supply is not None else None
            for channel, raw in zip(frame.channels, frame.analog, strict=True):
                self._emit(
                    SensorSample(
                        node=node,
                        channel=channel,
                        raw=raw,
                        volts=counts_to_volts(raw, self._adc_of(node, channel)),
                        time_s=now,
                        supply_v=supply,
                        rssi_dbm=self._rssi.get(node),
                    )
                )
            self._ask_about(frame.addr64, node)
        elif isinstance(frame, ReceivePacket):
            # A router in transparent mode: its serial text arrives as RF data.
            for line in frame.data.decode("ascii", errors="replace").splitlines():
                self._on_line(line, sender=frame.node)
        elif isinstance(frame, RemoteATResponse) and frame.frame_id in self._queries:
            self._answered(frame)
        elif isinstance(frame, ATResponse) and self._queries.get(frame.frame_id) == ("", "ND"):
            self._discovered(frame)
        elif isinstance(frame, TransmitStatus | ATResponse | RemoteATResponse):
            with self._replies_cv:
                self._replies[frame.frame_id] = frame
                self._replies_cv.notify_all()

    def _ask_about(self, addr64: int, node: str) -> None:
        """Remote AT queries for a node's name (once) and RSSI (now and then)."""
        asks = []
        if self.resolve_names and node not in self._asked_name:
            self._asked_name.add(node)
            asks.append("NI")
        if self.rssi_every_s is not None:
            # A rate limit on our own radio traffic, not data time: the real clock is right.
            now = time.monotonic()
            last = self._asked_rssi.get(node)
            if last is None or now - last >= self.rssi_every_s:
                self._asked_rssi[node] = now
                asks.append("DB")
        for command in asks:
            frame_id = next(self._frame_ids)
            self._queries[frame_id] = (node, command)
            with contextlib.suppress(DeviceError):  # link just dropped: ask next time
                self._send(RemoteATCommand(frame_id, addr64, command, options=0).build())

    def _discover(self) -> None:
        """Ask the coordinator which nodes have joined, and their names (AT ND)."""
        frame_id = next(self._frame_ids)
        self._queries[frame_id] = ("", "ND")
        with contextlib.suppress(DeviceError):  # link just dropped: asked again when up
            self._send(ATCommand(frame_id, "ND", b"").build())

    def _discovered(self, reply: ATResponse) -> None:
        """One node of the ND answer: MY(2) SH+SL(8) NI 0 ...; an empty one ends it."""
        data = reply.data
        if reply.status != 0 or not data:
            self._queries.pop(reply.frame_id, None)
            return
        if len(data) < 11:
            self._counts["malformed"] += 1
            return
        node = format_addr64(int.from_bytes(data[2:10], "big"))
        name = data[10:].split(b"\x00", 1)[0].decode("ascii", errors="replace").strip()
        if name:
            self._names[node] = name
            self._asked_name.add(node)

    def _answered(self, reply: RemoteATResponse) -> None:
        node, command = self._queries.pop(reply.frame_id)
        if reply.status != 0 or not reply.data:
            return
        if command == "NI":
            self._names[node] = reply.data.decode("ascii", errors="replace").strip()
        elif command == "DB":
            self._rssi[node] = -float(reply.data[-1])

    def _feed_text(self, data: bytes) -> None:
        buf = self._text
        buf += data
        *lines, rest = buf.replace(b"\r", b"\n").split(b"\n")
        for raw in lines:
            self._on_line(raw.decode("ascii", errors="replace"))
        if len(rest) > _MAX_LINE:
            self._text_dropped += len(rest)
            rest = b""
        self._text = bytearray(rest)

    def _on_line(self, line: str, sender: str | None = None) -> None:
        if not line.strip():
            return
        fields = line.split()
        if sender is not None and len(fields) == 1:
            line = f"{sender} {line}"
        reading = parse_text_line(line)
        if reading is None:
            if not line.lstrip().startswith("#"):
                self._counts["bad_lines"] += 1
            return
        if reading.raw is not None:
            adc = self._adc_of(reading.node, reading.channel)
            if not 0 <= reading.raw <= adc_full_scale(adc):
                self._counts["bad_lines"] += 1
                return
            volts = counts_to_volts(reading.raw, adc)
        else:
            assert reading.volts is not None
            volts = reading.volts
        self._emit(
            SensorSample(
                node=reading.node,
                channel=reading.channel,
                raw=reading.raw,
                volts=volts,
                time_s=self.clock(),
            )
        )

    def _adc_of(self, node: str, channel: str) -> Adc | SensorSpec:
        """The ADC that made a node's counts: its sensor's, else the feed's default."""
        spec = spec_for(node, channel, self.specs, self._names) if self.specs else None
        return spec if spec is not None else self.adc

    def _emit(self, sample: SensorSample) -> None:
        self._counts["samples"] += 1
        self._deliver(sample)

    def _deliver(self, item: object) -> None:
        with self._sinks_lock:
            sinks = list(self._sinks)
            if not sinks:
                self._put_sync(item)
                return
        for loop, q in sinks:
            with contextlib.suppress(RuntimeError):  # that loop is closed: its consumer is gone
                loop.call_soon_threadsafe(self._put_async, q, item)

    def _put_sync(self, item: object) -> None:
        while True:
            try:
                self._sync_q.put_nowait(item)
                return
            except queue.Full:
                # The oldest sample is the least useful one: drop it.
                with contextlib.suppress(queue.Empty):
                    self._sync_q.get_nowait()
                    self._counts["overflow"] += 1

    def _put_async(self, q: asyncio.Queue[object], item: object) -> None:
        if item is not _CLOSED and q.qsize() >= self._queue_size:
            with contextlib.suppress(asyncio.QueueEmpty):
                q.get_nowait()
                self._counts["overflow"] += 1
        q.put_nowait(item)
