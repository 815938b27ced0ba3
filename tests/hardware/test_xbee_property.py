"""Property tests of the streaming decoder: valid frames survive garbage, corruption and any split.

"Corruption" is designed so that the right answer is well defined:
- garbage is bytes without 0x7E, inserted only where the decoder is hunting for a start
  (at the beginning, or after a complete frame);
- a bad-checksum frame is a whole frame whose checksum byte is wrong (always detectable:
  one byte of a modular sum changed);
- a truncated frame (mode 2 only) is a strict prefix of an encoded frame, followed directly
  by the next frame's start byte or by the end of the stream. In mode 2 an unescaped 0x7E
  always starts a frame, so the cut is always detected. In mode 1 a 0x7E can sit inside a
  frame and a cut frame could swallow the next one's bytes with a 1/256 chance of a
  matching checksum, which is exactly why API mode 2 exists; so the mode 1 property with
  corruption uses frames whose bytes hold no 0x7E after the start byte.
"""

from __future__ import annotations

import itertools

from hypothesis import given
from hypothesis import strategies as st

from hardware.xbee import FrameDecoder, checksum, encode_frame, escape

NO_START = st.binary(min_size=1, max_size=12).map(lambda b: b.replace(b"\x7e", b"\x00"))


def frame_data(no_start_byte: bool) -> st.SearchStrategy[bytes]:
    data = st.binary(min_size=1, max_size=40)
    if not no_start_byte:
        return data

    def clean(b: bytes) -> bytes:
        b = b.replace(b"\x7e", b"\x00")
        # Keep the checksum off 0x7E too: one more byte moves it.
        return b + b"\x01" if checksum(b) == 0x7E else b

    return data.map(clean)


def bad_checksum_frame(data: bytes, escaped: bool) -> bytes:
    good = checksum(data)
    bad = next(v for v in (good ^ 0x01, good ^ 0x02) if v != 0x7E)
    body = len(data).to_bytes(2, "big") + data + bytes((bad,))
    return b"\x7e" + (escape(body) if escaped else body)


@st.composite
def streams(draw: st.DrawFn, escaped: bool, corrupt: bool) -> tuple[bytes, list[bytes], dict]:
    """A stream of frames mixed with garbage; returns it, the frames to expect and counts."""
    kinds = ["good", "garbage"] + (
        ["badsum"] + (["truncated"] if escaped else []) if corrupt else []
    )
    items = draw(st.lists(st.sampled_from(kinds), max_size=25))
    clean = corrupt and not escaped
    out = bytearray()
    expected: list[bytes] = []
    counts = {"bad": 0, "good_raw": 0, "pending": 0}
    hunting = True  # the decoder is looking for a start byte here
    last_truncated = False
    for kind in items:
        if kind == "garbage":
            if not hunting:
                continue
            out += draw(NO_START)
            continue
        data = draw(frame_data(clean))
        if kind == "good":
            raw = encode_frame(data, escaped=escaped)
            expected.append(data)
            counts["good_raw"] += len(raw)
            hunting, last_truncated = True, False
        elif kind == "badsum":
            raw = bad_checksum_frame(data, escaped)
            counts["bad"] += 1
            hunting, last_truncated = True, False
        else:
            whole = encode_frame(data, escaped=escaped)
            raw = whole[: draw(st.integers(1, len(whole) - 1))]
            counts["bad"] += 1
            # Nothing but a start byte (or the end) may follow a cut frame.
            hunting, last_truncated = False, True
        out += raw
        if last_truncated:
            counts["pending"] = len(raw)
    if last_truncated:
        counts["bad"] -= 1  # the cut frame at the very end is still waiting, not yet bad
    else:
        counts["pending"] = 0
    return bytes(out), expected, counts


def split(draw: st.DrawFn, stream: bytes) -> list[bytes]:
    cuts = sorted(draw(st.lists(st.integers(0, len(stream)), max_size=12)))
    bounds = [0, *cuts, len(stream)]
    return [stream[a:b] for a, b in itertools.pairwise(bounds)]


def run(escaped: bool, chunks: list[bytes]) -> tuple[list[bytes], FrameDecoder]:
    decoder = FrameDecoder(escaped)
    out: list[bytes] = []
    for chunk in chunks:
        out += decoder.feed(chunk)
    return out, decoder


def check(escaped: bool, corrupt: bool, data: st.DataObject) -> None:
    stream, expected, counts = data.draw(streams(escaped, corrupt))
    out, decoder = run(escaped, split(data.draw, stream))
    assert out == expected
    assert decoder.bad_frames == counts["bad"]
    assert decoder.pending == counts["pending"]
    # Every byte fed is in a delivered frame, dropped and counted, or still pending.
    assert decoder.dropped_bytes == len(stream) - counts["good_raw"] - counts["pending"]


@given(st.data())
def test_mode2_frames_survive_garbage_bad_checksums_and_cuts(data: st.DataObject) -> None:
    check(escaped=True, corrupt=True, data=data)


@given(st.data())
def test_mode1_frames_survive_garbage_and_bad_checksums(data: st.DataObject) -> None:
    check(escaped=False, corrupt=True, data=data)


@given(st.data())
def test_mode1_frames_holding_0x7e_survive_garbage_between_frames(data: st.DataObject) -> None:
    check(escaped=False, corrupt=False, data=data)


@given(st.booleans(), st.binary(max_size=300), st.data())
def test_any_bytes_never_raise_and_splitting_never_matters(
    escaped: bool, noise: bytes, data: st.DataObject
) -> None:
    whole, one = run(escaped, [noise])
    parts, many = run(escaped, split(data.draw, noise))
    assert parts == whole
    assert (many.bad_frames, many.dropped_bytes, many.pending) == (
        one.bad_frames,
        one.dropped_bytes,
        one.pending,
    )
    for frame in whole:
        # Only checksum-verified frames come out: re-encoding must reproduce the bytes.
        assert encode_frame(frame, escaped=escaped) in noise
    assert one.dropped_bytes + one.pending <= len(noise)


@st.composite
def messy(draw: st.DrawFn, escaped: bool) -> bytes:
    """Valid frames, frames cut anywhere and arbitrary bytes (0x7E included), interleaved."""
    out = bytearray()
    for kind in draw(st.lists(st.sampled_from(["frame", "cut", "noise"]), max_size=20)):
        if kind == "noise":
            out += draw(st.binary(max_size=8))
            continue
        raw = encode_frame(draw(frame_data(False)), escaped=escaped)
        out += raw if kind == "frame" else raw[: draw(st.integers(1, len(raw) - 1))]
    return bytes(out)


@given(st.booleans(), st.data())
def test_messy_streams_decode_the_same_however_they_are_split(
    escaped: bool, data: st.DataObject
) -> None:
    stream = data.draw(messy(escaped))
    whole, one = run(escaped, [stream])
    parts, many = run(escaped, split(data.draw, stream))
    singles, each = run(escaped, [bytes((b,)) for b in stream])
    assert parts == whole == singles
    counters = [(d.bad_frames, d.dropped_bytes, d.pending) for d in (one, many, each)]
    assert counters[0] == counters[1] == counters[2]
