"""A simulated XBee coordinator on a pseudo-terminal: router samples, local AT commands, faults."""

from __future__ import annotations

import contextlib
import errno
import os
import select
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from hardware.sim.pty_device import PtyDevice
from hardware.xbee import FrameDecoder, checksum, encode_frame, escape
from hardware.xbee_frames import (
    ADDR64_BROADCAST,
    ANALOG_CHANNELS,
    SUPPLY_BIT,
    ATCommand,
    ATResponse,
    FrameError,
    IOSampleFrame,
    ModemStatus,
    RemoteATCommand,
    RemoteATResponse,
    TransmitRequest,
    TransmitStatus,
    format_addr64,
    parse_addr64,
    parse_frame,
)

AT_OK = 0
AT_INVALID_COMMAND = 2
AT_INVALID_PARAMETER = 3
REMOTE_TX_FAILURE = 4
DELIVERY_OK = 0x00
DELIVERY_ADDRESS_NOT_FOUND = 0x24

# Parameters a host may read but not set (the radio answers "invalid parameter").
_READ_ONLY = frozenset({"HV", "VR", "SH", "SL", "MY", "AI", "OP", "OI", "%V", "DB", "NP"})


def _router_params(router: SimRouter, interval_s: float) -> dict[str, bytes]:
    """A router configured as docs/sensors.md says: its AD lines as ADC inputs (Dn=2)."""
    addr = bytes.fromhex(router.addr64)
    params = {
        "NI": router.node_id.encode("ascii"),
        "SH": addr[:4],
        "SL": addr[4:],
        "MY": router.addr16.to_bytes(2, "big"),
        "IR": min(0xFFFF, round(interval_s * 1000)).to_bytes(2, "big"),
        # A router's DB: the RSSI of the last packet it received (the coordinator's query).
        "DB": bytes((min(255, abs(router.rssi_dbm)),)),
        "DH": b"\x00\x00\x00\x00",
        "DL": b"\x00\x00\x00\x00",
    }
    for k, channel in enumerate(ANALOG_CHANNELS):
        params[f"D{k}"] = b"\x02" if channel in router.channels else b"\x00"
    return params


@dataclass(frozen=True)
class SimRouter:
    """One simulated sensor node (a router sampling its AD lines)."""

    addr64: str
    """16 hex digits."""
    addr16: int
    node_id: str
    channels: tuple[str, ...] = ("AD1",)
    rssi_dbm: int = -48
    """Signal strength the coordinator measures for this router's packets (its DB reply)."""


PinSource = Callable[[str, str, float], float]
"""(node id, channel, time) -> volts at the XBee pin."""


def _constant_source(node: str, channel: str, t: float) -> float:
    return 0.8


class XBeeCoordinatorTwin:
    """A coordinator XBee on a pty that reports its routers' IO samples.

    `port` is a stable symlink to the pty's slave (as udev's /dev/serial/by-id links are),
    so a driver reopens the same path after `unplug()` / `replug()`. With `interval_s`
    > 0 every router sends one 0x92 sample per interval (by `time_fn`); `send_samples()`
    sends a round at once. `api_mode` 1 or 2 speaks API frames and answers local AT
    commands (0x08, 0x09 queued until AC), remote AT (0x17) and transmit requests (0x10);
    `api_mode` 0 is transparent mode: one text line `NODE VALUE` per reading.
    """

    def __init__(
        self,
        routers: Sequence[SimRouter],
        *,
        api_mode: int = 1,
        interval_s: float = 1.0,
        source: PinSource = _constant_source,
        supply_v: float | None = 3.3,
        time_fn: Callable[[], float] = time.monotonic,
        addr64: str = "0013A20041A7B2C3",
        node_id: str = "FIELD-COORD",
        text_volts: bool = False,
        link_dir: str | None = None,
        reply_latency_s: float = 0.005,
    ) -> None:
        if api_mode not in (0, 1, 2):
            raise ValueError(f"api_mode must be 0 (text), 1 or 2, got {api_mode}")
        for r in routers:
            for ch in r.channels:
                if ch not in ANALOG_CHANNELS:
                    raise ValueError(f"router {r.node_id}: channel {ch!r} is not AD0..AD3")
        self.routers = tuple(routers)
        self.interval_s = interval_s
        self.source = source
        self.supply_v = supply_v
        self.time_fn = time_fn
        self.text_volts = text_volts
        """Transparent mode: send volts with a `V` suffix instead of ADC counts."""
        self.reply_latency_s = reply_latency_s
        """How long the radio takes to answer a command (a real one takes milliseconds)."""
        addr = parse_addr64(addr64)
        # What an XBee S2C (XB24C hardware 0x22) with Zigbee coordinator firmware 0x405F
        # answers; digi-xbee derives the protocol (Zigbee) and role (CE=1) from these.
        self.params: dict[str, bytes] = {
            "AP": bytes((api_mode,)),
            "HV": b"\x22\x41",
            "VR": b"\x40\x5f",
            "SH": addr.to_bytes(8, "big")[:4],
            "SL": addr.to_bytes(8, "big")[4:],
            "MY": b"\x00\x00",
            "NI": node_id.encode("ascii"),
            "CE": b"\x01",
            "SM": b"\x00",
            "ID": b"\x00" * 7 + b"\x2a",
            "OP": b"\x00" * 7 + b"\x2a",
            "OI": b"\x1f\x3c",
            "CH": b"\x0c",
            "AO": b"\x00",
            "AI": b"\x00",
            "BD": b"\x03",
            "NP": b"\x00\x54",
            "IR": b"\x00\x00",
            "EE": b"\x00",
            "NJ": b"\xff",
            "NT": b"\x3c",  # node discovery time: 6 s (in 100 ms)
            "D0": b"\x01",
            "D1": b"\x00",
            "D2": b"\x00",
            "D3": b"\x00",
            "%V": round((supply_v or 3.3) * 1000).to_bytes(2, "big"),
            "DB": b"\x00",
        }
        """The coordinator's AT parameters, by two-letter name."""
        self.remote_params: dict[str, dict[str, bytes]] = {
            r.addr64.upper(): _router_params(r, interval_s) for r in routers
        }
        """Each router's AT parameters, as remote AT commands (0x17) read and set them."""
        self.transmissions: list[tuple[str, bytes]] = []
        """(destination address, payload) of every transmit request (0x10) received."""
        self.at_log: list[ATCommand] = []
        """Every local AT command received, in order."""
        self.remote_log: list[tuple[str, str]] = []
        """(router address, command) of every remote AT command received, in order."""
        self.samples_sent = 0
        self.overflow_bytes = 0
        """Bytes not written because nobody read the pty and its buffer was full."""
        self._queued: dict[str, bytes] = {}
        self._decoder = FrameDecoder(escaped=api_mode == 2)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pty = PtyDevice("ttyXBEE0", prefix="xbee-twin-", directory=link_dir)
        self.port = self._pty.port
        """Path a driver opens (a symlink to the pty slave)."""
        self._silent = False
        self._corrupt = 0
        self._next_sample: float | None = None

    @property
    def api_mode(self) -> int:
        return self.params["AP"][0]

    # -- life cycle --------------------------------------------------------------------
    def start(self) -> XBeeCoordinatorTwin:
        """Plug in the pty and start sampling and answering."""
        if self._thread is not None:
            return self
        self.replug()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="xbee-twin", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        with self._lock:
            self._pty.close()

    def __enter__(self) -> XBeeCoordinatorTwin:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- fault injection ---------------------------------------------------------------
    def unplug(self) -> None:
        """Pull the USB cable: close the pty and remove the port's path."""
        with self._lock:
            self._pty.unplug()

    def replug(self) -> None:
        """Plug back in: a fresh pty behind the same path, decoder state reset."""
        with self._lock:
            self._pty.unplug()
            self._pty.plug()
            self._decoder = FrameDecoder(escaped=self.api_mode == 2)

    @property
    def plugged(self) -> bool:
        return self._pty.plugged

    @property
    def device(self) -> str | None:
        """The pty slave the symlink points at now."""
        return self._pty.device

    def silence(self, on: bool = True) -> None:
        """Stop (or resume) sending samples and answering, as a hung radio does.

        Explicit `send_samples()` calls send nothing either while silent.
        """
        self._silent = on

    def inject_garbage(self, data: bytes) -> None:
        """Write raw bytes to the line, as noise or a half-sent frame would."""
        self._write(data)

    def corrupt_next(self, n: int = 1) -> None:
        """Send the next `n` frames with a wrong checksum."""
        self._corrupt += n

    # -- sending -----------------------------------------------------------------------
    def send_samples(self, t: float | None = None) -> None:
        """One IO sample from every router, now (time `t` for the source)."""
        t = self.time_fn() if t is None else t
        for router in self.routers:
            self.send_sample(router, t)

    def send_sample(self, router: SimRouter, t: float) -> None:
        if self._silent:
            return
        volts = {ch: self.source(router.node_id, ch, t) for ch in router.channels}
        if self.api_mode == 0:
            for ch in ANALOG_CHANNELS:
                if ch in volts:
                    self._write(self._text_line(router, ch, volts[ch]).encode("ascii"))
            self.samples_sent += 1
            return
        mask = 0
        analog = []
        for k, ch in enumerate(ANALOG_CHANNELS):
            if ch in volts:
                mask |= 1 << k
                analog.append(_counts(volts[ch]))
        supply = None
        if self.supply_v is not None:
            mask |= SUPPLY_BIT
            supply = round(self.supply_v * 1000)  # millivolts, as S2C and XBee 3 report
        frame = IOSampleFrame(
            addr64=parse_addr64(router.addr64),
            addr16=router.addr16,
            options=0x01,
            digital_mask=0,
            analog_mask=mask,
            digital=None,
            analog=tuple(analog),
            supply=supply,
        )
        self.send_frame(frame.build())
        self.params["DB"] = bytes((min(255, abs(router.rssi_dbm)),))  # RSSI of the last packet
        self.samples_sent += 1

    def _text_line(self, router: SimRouter, channel: str, volts: float) -> str:
        value = f"{volts:.3f}V" if self.text_volts else str(_counts(volts))
        if len(router.channels) == 1 and channel == "AD1":
            return f"{router.node_id} {value}\r\n"
        return f"{router.node_id} {channel} {value}\r\n"

    def send_frame(self, frame_data: bytes) -> None:
        """Send one API frame (corrupted if `corrupt_next` asked for it)."""
        if self._corrupt > 0:
            self._corrupt -= 1
            bad = (checksum(frame_data) + 1) & 0xFF
            body = len(frame_data).to_bytes(2, "big") + frame_data + bytes((bad,))
            raw = b"\x7e" + (escape(body) if self.api_mode == 2 else body)
        else:
            raw = encode_frame(frame_data, escaped=self.api_mode == 2)
        self._write(raw)

    def _write(self, data: bytes) -> None:
        with self._lock:
            fd = self._pty.master
            if fd is None:
                return
            view = memoryview(data)
            while view:
                try:
                    n = os.write(fd, view)
                except BlockingIOError:
                    self.overflow_bytes += len(view)
                    return
                except OSError:
                    return
                view = view[n:]

    # -- the device's loop -------------------------------------------------------------
    def _run(self) -> None:
        if self.interval_s > 0:
            self._next_sample = self.time_fn() + self.interval_s
        if self.api_mode != 0:
            self.send_frame(ModemStatus(6).build())  # "coordinator started"
        while not self._stop.is_set():
            fd = self._pty.master
            if fd is None:
                self._stop.wait(0.02)
                continue
            wait = 0.02
            if self._next_sample is not None:
                wait = max(0.0, min(wait, self._next_sample - self.time_fn()))
            try:
                ready, _, _ = select.select([fd], [], [], wait)
                chunk = os.read(fd, 4096) if ready else b""
            except OSError as exc:
                # The pty was closed under us (unplug) or the slave side hung up.
                if exc.errno not in (errno.EIO, errno.EBADF, errno.EAGAIN):
                    raise
                chunk = b""
                self._stop.wait(0.01)
            if chunk and not self._silent and self.api_mode != 0:
                frames = self._decoder.feed(chunk)
                if frames and self.reply_latency_s > 0:
                    self._stop.wait(self.reply_latency_s)
                for data in frames:
                    with contextlib.suppress(ValueError):  # e.g. a non-ASCII AT command name
                        self._handle(data)
            if self._next_sample is not None:
                now = self.time_fn()
                if now >= self._next_sample:
                    if not self._silent:
                        self.send_samples(now)
                    self._next_sample = max(self._next_sample + self.interval_s, now)

    def _handle(self, data: bytes) -> None:
        try:
            frame = parse_frame(data)
        except FrameError:
            return  # a real radio ignores frames it cannot make sense of
        if isinstance(frame, ATCommand):
            self._handle_at(frame)
        elif isinstance(frame, RemoteATCommand):
            self._handle_remote_at(frame)
        elif isinstance(frame, TransmitRequest):
            self._handle_transmit(frame)

    def _handle_at(self, cmd: ATCommand) -> None:
        self.at_log.append(cmd)
        name = cmd.command.upper()
        status, value = AT_OK, b""
        old_mode = self.api_mode
        if name == "ND" and not cmd.parameter:
            self._node_discovery(cmd.frame_id)
            return
        if name in ("AC", "WR", "FR", "RE", "ND", "AS"):
            if name == "AC":
                self._apply_queued()
        elif not cmd.parameter:
            if name in self.params:
                value = self.params[name]
            else:
                status = AT_INVALID_COMMAND
        elif name in _READ_ONLY:
            status = AT_INVALID_PARAMETER
        elif name not in self.params and not (len(name) == 2 and name[0] in "DP"):
            status = AT_INVALID_COMMAND
        elif cmd.queued:
            self._queued[name] = cmd.parameter
        else:
            self._queued[name] = cmd.parameter
            self._apply_queued()
        if cmd.frame_id:
            mode = old_mode
            reply = ATResponse(cmd.frame_id, cmd.command, status, value).build()
            self._write(encode_frame(reply, escaped=mode == 2))
        if self.api_mode != old_mode:
            with self._lock:
                self._decoder = FrameDecoder(escaped=self.api_mode == 2)

    def _node_discovery(self, frame_id: int) -> None:
        """ND: one AT response per router that answers, as a Zigbee coordinator gives them.

        Each response holds MY, SH+SL, the router's NI (0-terminated), its parent's 16-bit
        address (the coordinator's, 0xFFFE as routers report), device type 1 (router), a
        status byte, the profile id (0xC105) and Digi's manufacturer id (0x101E). A real
        radio spreads them over NT; the twin sends them at once, and no end frame (Zigbee
        firmware sends none: a host waits out NT).
        """
        if not frame_id:
            return
        for router in self.routers:
            record = (
                router.addr16.to_bytes(2, "big")
                + bytes.fromhex(router.addr64)
                + router.node_id.encode("ascii")
                + b"\x00"
                + b"\xff\xfe"
                + b"\x01"
                + b"\x00"
                + b"\xc1\x05"
                + b"\x10\x1e"
            )
            self.send_frame(ATResponse(frame_id, "ND", AT_OK, record).build())

    def _apply_queued(self) -> None:
        self.params.update(self._queued)
        self._queued.clear()

    def _handle_remote_at(self, cmd: RemoteATCommand) -> None:
        target = format_addr64(cmd.addr64)
        self.remote_log.append((target, cmd.command.upper()))
        router = next((r for r in self.routers if r.addr64.upper() == target), None)
        if router is None:
            status, addr16 = REMOTE_TX_FAILURE, 0xFFFE
        else:
            status, addr16 = AT_OK, router.addr16
            if cmd.parameter:
                self.remote_params[target][cmd.command.upper()] = cmd.parameter
        if cmd.frame_id:
            value = b""
            if router is not None and not cmd.parameter:
                value = self.remote_params[target].get(cmd.command.upper(), b"")
            reply = RemoteATResponse(cmd.frame_id, cmd.addr64, addr16, cmd.command, status, value)
            self.send_frame(reply.build())

    def _handle_transmit(self, req: TransmitRequest) -> None:
        target = format_addr64(req.addr64)
        self.transmissions.append((target, req.data))
        known = req.addr64 == ADDR64_BROADCAST or any(
            r.addr64.upper() == target for r in self.routers
        )
        if req.frame_id:
            router = next((r for r in self.routers if r.addr64.upper() == target), None)
            status = TransmitStatus(
                req.frame_id,
                router.addr16 if router else 0xFFFE,
                0,
                DELIVERY_OK if known else DELIVERY_ADDRESS_NOT_FOUND,
                0,
            )
            self.send_frame(status.build())


def _counts(volts: float) -> int:
    """Pin volts -> 10-bit counts of a 1.2 V reference ADC, as an XBee S2C measures."""
    return max(0, min(1023, round(volts / 1.2 * 1023)))
