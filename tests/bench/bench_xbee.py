"""Benchmark: the streaming XBee frame decoder, beside digi-xbee's parser on the same frames."""

from __future__ import annotations

import random
import statistics
import time
from collections.abc import Callable

import pytest
from digi.xbee.models.mode import OperatingMode
from digi.xbee.packets import factory
from digi.xbee.packets.base import XBeeAPIPacket

from hardware.xbee import FrameDecoder, encode_frame
from hardware.xbee_frames import ATResponse, IOSampleFrame, ReceivePacket, parse_frame

N_FRAMES = 20_000
REPEATS = 5
TARGET_FPS = 100_000


def make_frames(n: int) -> list[bytes]:
    """A field's traffic: mostly IO samples (some needing escapes), AT replies, text packets."""
    rng = random.Random(4)
    frames = []
    for k in range(n):
        addr = 0x0013A20040520000 | rng.randrange(1 << 16)
        kind = k % 10
        if kind < 7:
            analog = tuple(rng.randrange(1024) for _ in range(2))
            frame = IOSampleFrame(addr, 0x7D84, 0x01, 0, 0x86, None, analog, supply=3300)
        elif kind < 9:
            frame = ATResponse(k % 255 + 1, "DB", 0, bytes((rng.randrange(40, 90),)))
        else:
            frame = ReceivePacket(
                addr, 0x1234, 0x01, f"S{k % 5 + 1} {rng.randrange(1024)}\r\n".encode()
            )
        frames.append(frame.build())
    return frames


def median_rate(n: int, fn: Callable[[], object]) -> float:
    """Frames per second of `fn` (handling `n` frames), median of REPEATS runs."""
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return n / statistics.median(times)


def chunks(stream: bytes, size: int) -> list[bytes]:
    return [stream[i : i + size] for i in range(0, len(stream), size)]


@pytest.mark.parametrize("escaped", [False, True], ids=["api1", "api2"])
def test_decoder_vs_digi_xbee(escaped: bool) -> None:
    frames = make_frames(N_FRAMES)
    wire = [encode_frame(f, escaped=escaped) for f in frames]
    stream = b"".join(wire)
    parts = chunks(stream, 4096)  # what a serial read hands over when the line is busy
    small = chunks(stream, 32)  # and when it trickles in at 9600 baud
    mode = OperatingMode.ESCAPED_API_MODE if escaped else OperatingMode.API_MODE

    def ours_decode(pieces: list[bytes]) -> Callable[[], object]:
        def run() -> None:
            decoder = FrameDecoder(escaped)
            got = 0
            for piece in pieces:
                got += len(decoder.feed(piece))
            assert got == N_FRAMES

        return run

    def ours_decode_parse() -> None:
        decoder = FrameDecoder(escaped)
        for piece in parts:
            for data in decoder.feed(piece):
                parse_frame(data)

    # digi-xbee's reader splits and unescapes byte by byte off the port before building
    # packets; here it gets the frames already split, so it does less than we do.
    def digi_parse() -> None:
        for raw in wire:
            data = XBeeAPIPacket.unescape_data(bytearray(raw)) if escaped else bytearray(raw)
            factory.build_frame(data, mode)

    ours = median_rate(N_FRAMES, ours_decode(parts))
    ours_small = median_rate(N_FRAMES, ours_decode(small))
    ours_parse = median_rate(N_FRAMES, ours_decode_parse)
    digi = median_rate(N_FRAMES, digi_parse)
    name = "API mode 2 (escaped)" if escaped else "API mode 1"
    print(
        f"\n[bench_xbee] {name}, {N_FRAMES} frames ({len(stream)} bytes), median of {REPEATS}:\n"
        f"  fieldwatch FrameDecoder, 4096-byte reads : {ours:>12,.0f} frames/s\n"
        f"  fieldwatch FrameDecoder, 32-byte reads   : {ours_small:>12,.0f} frames/s\n"
        f"  fieldwatch decode + parse_frame          : {ours_parse:>12,.0f} frames/s\n"
        f"  digi-xbee factory.build_frame (presplit) : {digi:>12,.0f} frames/s\n"
        f"  ratio decoder / digi-xbee                : {ours / digi:>12.1f} x"
    )
    assert ours >= TARGET_FPS
    # Ratios to the reference measured in the same run hold on a busy machine too.
    assert ours_small > digi
    assert ours_parse > digi  # decoding and parsing still beats digi-xbee's parsing alone
