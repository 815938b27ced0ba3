"""XBee API frame types: each one's fields, built to and parsed from frame data (docs/sensors.md).

hardware/xbee.py puts frame data on the wire and takes it off again.
"""

from __future__ import annotations

from dataclasses import dataclass

from core.errors import DeviceError

ANALOG_CHANNELS = ("AD0", "AD1", "AD2", "AD3")
SUPPLY_BIT = 0x80
"""Bit 7 of the analog channel mask: the frame carries the supply voltage last."""

ADDR16_UNKNOWN = 0xFFFE
ADDR64_BROADCAST = 0x000000000000FFFF


class FrameError(DeviceError):
    """A frame with a valid checksum whose content does not fit its frame type."""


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
