"""XBee bytes off the wire: the API frame codec (modes 1 and 2), its streaming decoder, text lines.

What a frame's data means (IO samples, AT commands, transmit requests...) is in
hardware/xbee_frames.py.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

START = 0x7E
ESCAPE = 0x7D
XON = 0x11
XOFF = 0x13
_ESCAPE_RE = re.compile(b"[%s]" % re.escape(bytes((START, ESCAPE, XON, XOFF))))
"""The bytes API mode 2 escapes."""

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
            s = self._next_start(buf, pos, end)
            if s < 0:
                return end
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
            s = self._next_start(buf, pos, end)
            if s < 0:
                return end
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

    def _next_start(self, buf: bytearray, pos: int, end: int) -> int:
        """The first start byte at or after `pos` (-1: none); the bytes before it are dropped."""
        s = buf.find(START, pos)
        self.dropped_bytes += (end if s < 0 else s) - pos
        return s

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
