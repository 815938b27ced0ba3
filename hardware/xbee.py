"""XBee API frames (modes 1 and 2): codec, streaming decoder, frame types, text lines."""

from __future__ import annotations

import re
from dataclasses import dataclass

from core.errors import DeviceError

START = 0x7E
ESCAPE = 0x7D
XON = 0x11
XOFF = 0x13
_ESCAPE_RE = re.compile(rb"[\x7e\x7d\x11\x13]")

MAX_FRAME_DATA = 20 + 256
"""Longest frame data the decoder accepts (276 bytes); a longer length field is corruption.

The largest API frames Digi documents for the radios fieldwatch speaks to carry the
largest RF payload: NP (Maximum Packet Payload Bytes) is at most 0xFF = 255 on Zigbee
firmware (S2, S2C, XBee 3; fragmentation included) and 256 on the 900HP DigiMesh
radios. The biggest header in front of that payload is the 0x11 Explicit Addressing
Command frame's 20 bytes (0x91 Explicit Rx Indicator: 18, 0x90 Receive Packet: 12);
every other frame type (IO samples, AT and remote AT, route records, node
identification) is far shorter. So no radio sends more than 20 + 256 bytes of frame
data, and a longer length field means the decoder locked onto a byte that is not a
frame start. The bound is also what a noise burst can cost in API mode 1: a bogus
start byte whose length field is plausible holds later frames back until at most
this many bytes (plus 4) have arrived and its checksum has failed.
"""

ANALOG_CHANNELS = ("AD0", "AD1", "AD2", "AD3")
SUPPLY_BIT = 0x80
"""Bit 7 of the analog channel mask: the frame carries the supply voltage last."""

ADDR16_UNKNOWN = 0xFFFE
ADDR64_BROADCAST = 0x000000000000FFFF


class FrameError(DeviceError):
    """A frame with a valid checksum whose content does not fit its frame type."""


def checksum(frame_data: bytes) -> int:
    """The API checksum: 0xFF minus the low byte of the sum of the frame data."""
    return 0xFF - (sum(frame_data) & 0xFF)


def escape(raw: bytes) -> bytes:
    """API mode 2 escaping of bytes that follow the start byte."""
    return _ESCAPE_RE.sub(lambda m: bytes((ESCAPE, m.group()[0] ^ 0x20)), raw)


def encode_frame(frame_data: bytes, *, escaped: bool) -> bytes:
    """One API frame on the wire: start, length, frame data, checksum.

    With `escaped` (API mode 2, AP=2) every 0x7E 0x7D 0x11 0x13 after the start byte,
    in the length and checksum too, is sent as 0x7D followed by the byte XOR 0x20.
    """
    n = len(frame_data)
    if not 0 < n <= 0xFFFF:
        raise ValueError(f"frame data must be 1..65535 bytes, got {n}")
    body = bytes((n >> 8, n & 0xFF)) + bytes(frame_data) + bytes((checksum(frame_data),))
    return bytes((START,)) + (escape(body) if escaped else body)


class FrameDecoder:
    """Streaming API frame decoder: feed it bytes as they come, get frame data back.

    Chunks may be split anywhere. Bytes before a start byte, frames with a bad
    checksum and (in mode 2) frames cut short by the next start byte are dropped
    and counted; decoding resumes at the next start byte after the bad one's, so
    frames that lay inside a bad frame's claimed span are still decoded. A length
    field over `max_length` is rejected as soon as it is read, without waiting for
    the bytes it claims: in mode 1 (where a 0x7E inside a frame is data and only the
    checksum can expose a bogus start) a noise burst holds later frames back by at
    most one `max_length` frame's worth of bytes. Bad input never raises.
    """

    def __init__(self, escaped: bool, *, max_length: int = MAX_FRAME_DATA) -> None:
        self.escaped = escaped
        """API mode 2 (AP=2) when True, API mode 1 when False."""
        self.max_length = max_length
        self.frames = 0
        """Frames delivered so far."""
        self.dropped_bytes = 0
        """Raw bytes discarded: garbage, and the bytes of bad or cut-short frames."""
        self.bad_frames = 0
        """Frames discarded for a bad checksum, an impossible length or a cut-short body."""
        self._buf = bytearray()
        self._min_len = 0

    @property
    def pending(self) -> int:
        """Raw bytes held back, waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget buffered bytes (after the port was reopened); counters are kept."""
        self.dropped_bytes += len(self._buf)
        self._buf.clear()
        self._min_len = 0

    def feed(self, chunk: bytes) -> list[bytes]:
        """Add received bytes; returns the complete, checksum-verified frames' data in order."""
        buf = self._buf
        buf += chunk
        if len(buf) < self._min_len and not (self.escaped and START in chunk):
            # Still short of the frame being waited for (and, in mode 2, no start byte
            # that could cut it): nothing can be decided yet.
            return []
        self._min_len = 0
        out: list[bytes] = []
        pos = self._decode_escaped(buf, out) if self.escaped else self._decode_plain(buf, out)
        if pos:
            del buf[:pos]
        self.frames += len(out)
        return out

    def _decode_plain(self, buf: bytearray, out: list[bytes]) -> int:
        """Mode 1: the length field alone says where a frame ends. Returns bytes consumed."""
        pos = 0
        end = len(buf)
        max_length = self.max_length
        while True:
            s = buf.find(START, pos)
            if s < 0:
                self.dropped_bytes += end - pos
                return end
            self.dropped_bytes += s - pos
            pos = s
            if end - s < 3:
                return pos
            n = (buf[s + 1] << 8) | buf[s + 2]
            if n == 0 or n > max_length:
                # No radio sends this: reject now instead of waiting for n bytes that
                # would hold every frame behind them hostage (7E 03 F0 claims 1008).
                self._bad(1)
                pos = s + 1
                continue
            stop = s + 3 + n
            if stop >= end:
                # A plausible length: only the checksum can tell, so wait, at most
                # max_length + 4 bytes from s. Later frames wait with it; they are
                # decoded from the buffer once this one is judged.
                self._min_len = n + 4
                return pos
            data = bytes(buf[s + 3 : stop])
            if (sum(data) + buf[stop]) & 0xFF == 0xFF:
                out.append(data)
                pos = stop + 1
            else:
                # The length may be the corrupt part: resync at the first start after s,
                # not after the claimed end, so frames inside the bogus span survive.
                self._bad(1)
                pos = s + 1

    def _decode_escaped(self, buf: bytearray, out: list[bytes]) -> int:
        """Mode 2: as mode 1, and an unescaped 0x7E always starts a new frame."""
        pos = 0
        end = len(buf)
        max_length = self.max_length
        while True:
            s = buf.find(START, pos)
            if s < 0:
                self.dropped_bytes += end - pos
                return end
            self.dropped_bytes += s - pos
            pos = s
            nxt = buf.find(START, s + 1)
            if nxt >= 0:
                # Usual case: one good frame spans exactly up to the next start byte.
                u = _unescape_span(bytes(buf[s + 1 : nxt]))
                if u is not None and len(u) >= 3 and len(u) == ((u[0] << 8) | u[1]) + 3:
                    n = len(u) - 3
                    if 0 < n <= max_length and sum(u, -u[0] - u[1]) & 0xFF == 0xFF:
                        out.append(u[2 : 2 + n])
                        pos = nxt
                        continue
            limit = end if nxt < 0 else nxt
            header, i = _unescape(buf, s + 1, limit, 2)
            if len(header) < 2:
                if nxt < 0:
                    return pos
                self._bad(nxt - s)
                pos = nxt
                continue
            n = (header[0] << 8) | header[1]
            if n == 0 or n > max_length:
                self._bad(1)
                pos = s + 1
                continue
            body, i = _unescape(buf, i, limit, n + 1)
            if len(body) < n + 1:
                if nxt < 0:
                    self._min_len = n + 4
                    return pos
                self._bad(nxt - s)
                pos = nxt
                continue
            if sum(body) & 0xFF == 0xFF:
                out.append(body[:n])
                pos = i
            else:
                self._bad(1)
                pos = s + 1

    def _bad(self, dropped: int) -> None:
        self.bad_frames += 1
        self.dropped_bytes += dropped


def _unescape_span(raw: bytes) -> bytes | None:
    """A whole span unescaped at once; None for spans only the careful path may judge
    (an escape right after an escape, or a dangling one at the end)."""
    if ESCAPE not in raw:
        return raw
    parts = raw.split(b"\x7d")
    if not all(parts[1:]):
        return None
    return parts[0] + b"".join(bytes((p[0] ^ 0x20,)) + p[1:] for p in parts[1:])


def _unescape(buf: bytearray, i: int, limit: int, count: int) -> tuple[bytes, int]:
    """Up to `count` unescaped bytes from buf[i:limit], and the raw index after them.

    An escape byte whose partner lies at or beyond `limit` is left unread.
    """
    stop = min(limit, i + count)
    if buf.find(ESCAPE, i, stop) < 0:
        return bytes(buf[i:stop]), stop
    out = bytearray()
    while len(out) < count:
        want = count - len(out)
        j = buf.find(ESCAPE, i, min(limit, i + want))
        if j < 0:
            stop = min(limit, i + want)
            out += buf[i:stop]
            i = stop
            break
        out += buf[i:j]
        if j + 1 >= limit:
            return bytes(out), j
        out.append(buf[j + 1] ^ 0x20)
        i = j + 2
    return bytes(out), i


# --- addresses ---------------------------------------------------------------------------


def format_addr64(addr64: int) -> str:
    """A 64-bit address as 16 upper-case hex digits, the form used everywhere in fieldwatch."""
    return f"{addr64:016X}"


def parse_addr64(text: str) -> int:
    """16 hex digits (spaces, colons and a 0x prefix allowed) -> the 64-bit address."""
    digits = text.strip().lower().removeprefix("0x").replace(":", "").replace(" ", "")
    if len(digits) != 16 or not _is_hex(digits):
        raise ValueError(f"not a 64-bit XBee address (16 hex digits): {text!r}")
    return int(digits, 16)


def _is_hex(s: str) -> bool:
    return all(c in "0123456789abcdefABCDEF" for c in s)


def _need(data: bytes, n: int, what: str) -> None:
    if len(data) < n:
        raise FrameError(f"{what} frame too short: {len(data)} bytes, need at least {n}")


def _command(raw: bytes) -> str:
    return raw.decode("ascii", errors="replace")


# --- frame types -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class IOSampleFrame:
    """0x92 IO data sample RX indicator: one sample of a remote node's enabled lines."""

    FRAME_TYPE = 0x92

    addr64: int
    addr16: int
    options: int
    digital_mask: int
    analog_mask: int
    """Bits 0..3: AD0..AD3 present; bit 7: supply voltage present (last)."""
    digital: int | None
    """Digital line states (bit per DIO line), present only when `digital_mask` is non-zero."""
    analog: tuple[int, ...]
    """ADC counts of the enabled channels AD0..AD3, in channel order."""
    supply: int | None = None
    """Supply voltage reading in ADC counts, when analog mask bit 7 is set."""
    num_samples: int = 1

    @property
    def node(self) -> str:
        return format_addr64(self.addr64)

    @property
    def channels(self) -> tuple[str, ...]:
        """Names of the channels in `analog`, e.g. ('AD1', 'AD2')."""
        return tuple(name for k, name in enumerate(ANALOG_CHANNELS) if self.analog_mask >> k & 1)

    def analog_by_channel(self) -> dict[str, int]:
        return dict(zip(self.channels, self.analog, strict=True))

    def build(self) -> bytes:
        if len(self.analog) != len(self.channels):
            raise ValueError("analog values do not match the analog mask")
        out = bytearray((self.FRAME_TYPE,))
        out += self.addr64.to_bytes(8, "big") + self.addr16.to_bytes(2, "big")
        out += bytes((self.options, self.num_samples))
        out += self.digital_mask.to_bytes(2, "big") + bytes((self.analog_mask,))
        if self.digital_mask:
            out += (self.digital or 0).to_bytes(2, "big")
        for value in self.analog:
            out += value.to_bytes(2, "big")
        if self.analog_mask & SUPPLY_BIT:
            out += (self.supply or 0).to_bytes(2, "big")
        return bytes(out)

    @classmethod
    def parse(cls, data: bytes) -> IOSampleFrame:
        _need(data, 16, "IO sample")
        digital_mask = int.from_bytes(data[13:15], "big")
        analog_mask = data[15]
        i = 16
        digital = None
        if digital_mask:
            _need(data, i + 2, "IO sample")
            digital = int.from_bytes(data[i : i + 2], "big")
            i += 2
        count = bin(analog_mask & 0x0F).count("1")
        has_supply = bool(analog_mask & SUPPLY_BIT)
        _need(data, i + 2 * (count + has_supply), "IO sample")
        analog = tuple(int.from_bytes(data[i + 2 * k : i + 2 * k + 2], "big") for k in range(count))
        i += 2 * count
        supply = int.from_bytes(data[i : i + 2], "big") if has_supply else None
        return cls(
            addr64=int.from_bytes(data[1:9], "big"),
            addr16=int.from_bytes(data[9:11], "big"),
            options=data[11],
            num_samples=data[12],
            digital_mask=digital_mask,
            analog_mask=analog_mask,
            digital=digital,
            analog=analog,
            supply=supply,
        )


@dataclass(frozen=True, slots=True)
class ReceivePacket:
    """0x90 receive packet: RF data from a remote node (what a transparent router sends)."""

    FRAME_TYPE = 0x90

    addr64: int
    addr16: int
    options: int
    data: bytes

    @property
    def node(self) -> str:
        return format_addr64(self.addr64)

    def build(self) -> bytes:
        head = bytes((self.FRAME_TYPE,)) + self.addr64.to_bytes(8, "big")
        return head + self.addr16.to_bytes(2, "big") + bytes((self.options,)) + self.data

    @classmethod
    def parse(cls, data: bytes) -> ReceivePacket:
        _need(data, 12, "receive packet")
        return cls(
            addr64=int.from_bytes(data[1:9], "big"),
            addr16=int.from_bytes(data[9:11], "big"),
            options=data[11],
            data=bytes(data[12:]),
        )


@dataclass(frozen=True, slots=True)
class TransmitRequest:
    """0x10 transmit request: send RF data to a remote node."""

    FRAME_TYPE = 0x10

    frame_id: int
    addr64: int
    data: bytes
    addr16: int = ADDR16_UNKNOWN
    radius: int = 0
    options: int = 0

    def build(self) -> bytes:
        out = bytes((self.FRAME_TYPE, self.frame_id)) + self.addr64.to_bytes(8, "big")
        out += self.addr16.to_bytes(2, "big") + bytes((self.radius, self.options))
        return out + self.data

    @classmethod
    def parse(cls, data: bytes) -> TransmitRequest:
        _need(data, 14, "transmit request")
        return cls(
            frame_id=data[1],
            addr64=int.from_bytes(data[2:10], "big"),
            addr16=int.from_bytes(data[10:12], "big"),
            radius=data[12],
            options=data[13],
            data=bytes(data[14:]),
        )


@dataclass(frozen=True, slots=True)
class TransmitStatus:
    """0x8B transmit status: the outcome of a transmit request."""

    FRAME_TYPE = 0x8B

    frame_id: int
    addr16: int
    retries: int
    delivery_status: int
    """0 means delivered."""
    discovery_status: int = 0

    @property
    def delivered(self) -> bool:
        return self.delivery_status == 0

    def build(self) -> bytes:
        head = bytes((self.FRAME_TYPE, self.frame_id)) + self.addr16.to_bytes(2, "big")
        return head + bytes((self.retries, self.delivery_status, self.discovery_status))

    @classmethod
    def parse(cls, data: bytes) -> TransmitStatus:
        _need(data, 7, "transmit status")
        return cls(
            frame_id=data[1],
            addr16=int.from_bytes(data[2:4], "big"),
            retries=data[4],
            delivery_status=data[5],
            discovery_status=data[6],
        )


@dataclass(frozen=True, slots=True)
class ATCommand:
    """0x08 AT command (applied at once) or 0x09 (queued until AC or an 0x08)."""

    frame_id: int
    command: str
    parameter: bytes = b""
    queued: bool = False

    @property
    def frame_type(self) -> int:
        return 0x09 if self.queued else 0x08

    def build(self) -> bytes:
        return bytes((self.frame_type, self.frame_id)) + _at_name(self.command) + self.parameter

    @classmethod
    def parse(cls, data: bytes) -> ATCommand:
        _need(data, 4, "AT command")
        return cls(
            frame_id=data[1],
            command=_command(data[2:4]),
            parameter=bytes(data[4:]),
            queued=data[0] == 0x09,
        )


@dataclass(frozen=True, slots=True)
class ATResponse:
    """0x88 AT command response."""

    FRAME_TYPE = 0x88

    frame_id: int
    command: str
    status: int
    """0 OK, 1 error, 2 invalid command, 3 invalid parameter."""
    data: bytes = b""

    def build(self) -> bytes:
        head = bytes((self.FRAME_TYPE, self.frame_id)) + _at_name(self.command)
        return head + bytes((self.status,)) + self.data

    @classmethod
    def parse(cls, data: bytes) -> ATResponse:
        _need(data, 5, "AT response")
        return cls(
            frame_id=data[1], command=_command(data[2:4]), status=data[4], data=bytes(data[5:])
        )


@dataclass(frozen=True, slots=True)
class RemoteATCommand:
    """0x17 remote AT command request (e.g. to switch a remote pin)."""

    FRAME_TYPE = 0x17

    frame_id: int
    addr64: int
    command: str
    parameter: bytes = b""
    addr16: int = ADDR16_UNKNOWN
    options: int = 0x02
    """0x02: apply changes on the remote at once."""

    def build(self) -> bytes:
        out = bytes((self.FRAME_TYPE, self.frame_id)) + self.addr64.to_bytes(8, "big")
        out += self.addr16.to_bytes(2, "big") + bytes((self.options,))
        return out + _at_name(self.command) + self.parameter

    @classmethod
    def parse(cls, data: bytes) -> RemoteATCommand:
        _need(data, 15, "remote AT command")
        return cls(
            frame_id=data[1],
            addr64=int.from_bytes(data[2:10], "big"),
            addr16=int.from_bytes(data[10:12], "big"),
            options=data[12],
            command=_command(data[13:15]),
            parameter=bytes(data[15:]),
        )


@dataclass(frozen=True, slots=True)
class RemoteATResponse:
    """0x97 remote AT command response."""

    FRAME_TYPE = 0x97

    frame_id: int
    addr64: int
    addr16: int
    command: str
    status: int
    data: bytes = b""

    def build(self) -> bytes:
        out = bytes((self.FRAME_TYPE, self.frame_id)) + self.addr64.to_bytes(8, "big")
        out += self.addr16.to_bytes(2, "big") + _at_name(self.command)
        return out + bytes((self.status,)) + self.data

    @classmethod
    def parse(cls, data: bytes) -> RemoteATResponse:
        _need(data, 15, "remote AT response")
        return cls(
            frame_id=data[1],
            addr64=int.from_bytes(data[2:10], "big"),
            addr16=int.from_bytes(data[10:12], "big"),
            command=_command(data[12:14]),
            status=data[14],
            data=bytes(data[15:]),
        )


@dataclass(frozen=True, slots=True)
class ModemStatus:
    """0x8A modem status (0 hardware reset, 2 joined network, 6 coordinator started...)."""

    FRAME_TYPE = 0x8A

    status: int

    def build(self) -> bytes:
        return bytes((self.FRAME_TYPE, self.status))

    @classmethod
    def parse(cls, data: bytes) -> ModemStatus:
        _need(data, 2, "modem status")
        return cls(status=data[1])


@dataclass(frozen=True, slots=True)
class UnknownFrame:
    """A frame of a type this module does not decode, kept as it came."""

    frame_type: int
    payload: bytes

    def build(self) -> bytes:
        return bytes((self.frame_type,)) + self.payload


Frame = (
    IOSampleFrame
    | ReceivePacket
    | TransmitRequest
    | TransmitStatus
    | ATCommand
    | ATResponse
    | RemoteATCommand
    | RemoteATResponse
    | ModemStatus
)

_PARSERS = {
    0x92: IOSampleFrame.parse,
    0x90: ReceivePacket.parse,
    0x10: TransmitRequest.parse,
    0x8B: TransmitStatus.parse,
    0x08: ATCommand.parse,
    0x09: ATCommand.parse,
    0x88: ATResponse.parse,
    0x17: RemoteATCommand.parse,
    0x97: RemoteATResponse.parse,
    0x8A: ModemStatus.parse,
}


def parse_frame(data: bytes) -> Frame | UnknownFrame:
    """Frame data (API id + payload) -> its frame object; raises FrameError when malformed."""
    if not data:
        raise FrameError("empty frame data")
    parser = _PARSERS.get(data[0])
    if parser is None:
        return UnknownFrame(frame_type=data[0], payload=bytes(data[1:]))
    return parser(data)


def _at_name(command: str) -> bytes:
    raw = command.encode("ascii")
    if len(raw) != 2:
        raise ValueError(f"AT command names are two characters, got {command!r}")
    return raw


# --- transparent (AT) mode text convention -----------------------------------------------


@dataclass(frozen=True, slots=True)
class TextReading:
    """One reading sent as a text line by a node in transparent mode."""

    node: str
    channel: str
    raw: int | None
    """ADC counts, when the value had no `V` suffix."""
    volts: float | None
    """Pin volts, when the value had a `V` suffix."""


_CHANNEL_RE = re.compile(r"^AD[0-3]$", re.IGNORECASE)
_HEX16_RE = re.compile(r"^[0-9A-Fa-f]{16}$")


def normalise_node(node: str) -> str:
    """16 hex digits are an address and are upper-cased; anything else is a node name."""
    return node.upper() if _HEX16_RE.match(node) else node


def parse_text_line(line: str, *, default_channel: str = "AD1") -> TextReading | None:
    """`NODE VALUE` or `NODE CHANNEL VALUE` -> a reading; None for a blank, comment or bad line.

    NODE is a 64-bit address (16 hex digits) or a node name without spaces; CHANNEL is
    AD0..AD3 (default AD1, the paper's wiring); VALUE is ADC counts (an integer) or pin
    volts with a `V` suffix (`0.93V`).
    """
    fields = line.strip().split()
    if not fields or fields[0].startswith("#"):
        return None
    if len(fields) == 2:
        node, value = fields
        channel = default_channel
    elif len(fields) == 3 and _CHANNEL_RE.match(fields[1]):
        node, channel, value = fields
    else:
        return None
    channel = channel.upper()
    try:
        if value[-1:] in ("V", "v"):
            volts = float(value[:-1])
            if not 0.0 <= volts < 100.0:
                return None
            return TextReading(normalise_node(node), channel, None, volts)
        raw = int(value, 10)
    except ValueError:
        return None
    if raw < 0:
        return None
    return TextReading(normalise_node(node), channel, raw, None)
