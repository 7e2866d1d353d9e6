"""The Python link codec (hil/protocol.py) under hypothesis: its Parser and CanDecoder never
raise and count every frame once, accept only frames that encode back to themselves, round-trip
every message of the schema, and resynchronise after garbage (docs/protocol.md).

The hypothesis profile (tests/conftest.py) is derandomized with a bounded number of examples:
every run tries the same cases.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twsbr.codegen.protocol import CAN_BASE_ID, SCHEMA, WIRE_LEN
from twsbr.hil.protocol import BY_NAME, CanDecoder, Frame, Parser, crc16_x25, encode, to_can

RANGES = {"u8": (0, 0xFF), "u16": (0, 0xFFFF), "i16": (-0x8000, 0x7FFF)}
KEY = 0x1D2E  # the session every parser below is in (frames but hellos carry it in their CRC)
HELLO = next(m for m in SCHEMA if m.hello)
NUMBERED = [m for m in SCHEMA if not m.hello]


def fields_of(msg):
    return st.fixed_dictionaries({f: st.integers(*RANGES[t]) for f, t in msg.fields})


@st.composite
def messages(draw, kinds=SCHEMA):
    """(name, seq, fields) of any message."""
    m = draw(st.sampled_from(kinds))
    return m.name, draw(st.integers(0, 0xFF)), draw(fields_of(m))


def _frame(m) -> bytes:
    return encode(m[0], m[1], KEY, **m[2])


@st.composite
def damaged(draw):
    """A valid frame with one byte changed (possibly into a delimiter) or cut short."""
    frame = bytearray(_frame(draw(messages())))
    if draw(st.booleans()):
        frame[draw(st.integers(0, WIRE_LEN - 1))] ^= draw(st.integers(1, 0xFF))
        return bytes(frame)
    return bytes(frame[: draw(st.integers(0, WIRE_LEN))])


@st.composite
def recrc(draw):
    """A valid frame with COBS bytes changed (to non-zero ones) under a new, right CRC trailer:
    what gets past the CRC to the COBS, id and padding checks."""
    frame = bytearray(_frame(draw(messages())))
    for _ in range(draw(st.integers(1, 3))):
        frame[draw(st.integers(0, 9))] = draw(st.integers(1, 0xFF))
    crc = crc16_x25(bytes(frame[:10])) ^ KEY
    frame[10:13] = bytes((0x40 | (crc & 0x3F), 0x40 | ((crc >> 6) & 0x3F), 0x40 | ((crc >> 12) & 0x0F)))
    return bytes(frame)


# byte streams with valid, damaged and truncated frames and garbage between them
streams = st.lists(st.one_of(messages().map(_frame), damaged(), recrc(), st.binary(max_size=40)), max_size=25).map(b"".join)


def _frames_in(stream: bytes) -> int:
    """Frames a stream holds: delimiters that end a non-empty run of bytes."""
    return sum(1 for i, b in enumerate(stream) if b == 0 and i > 0 and stream[i - 1] != 0)


def _pieces(stream: bytes) -> list[bytes]:
    """The stream cut after each delimiter."""
    pieces = stream.split(b"\0")
    return [p + b"\0" for p in pieces[:-1]] + ([pieces[-1]] if pieces[-1] else [])


def _chunks(stream: bytes, cuts: list[int]) -> list[bytes]:
    at = sorted({c % (len(stream) + 1) for c in cuts} | {0, len(stream)})
    return [stream[a:b] for a, b in zip(at, at[1:])]


@pytest.mark.parametrize("msg", SCHEMA, ids=[m.name for m in SCHEMA])
@given(data=st.data())
def test_every_message_round_trips_on_serial_and_can(msg, data):
    seq = data.draw(st.integers(0, 0xFF))
    fields = data.draw(fields_of(msg))
    want = Frame(msg.name, seq, fields)
    frame = encode(msg.name, seq, KEY, **fields)
    assert len(frame) == WIRE_LEN + 1 and frame[-1] == 0 and 0 not in frame[:-1]
    assert Parser(key=KEY).feed(frame) == [want]
    assert Parser(accept_direction=msg.direction, key=KEY).feed(frame) == [want]
    other = Parser(accept_direction="fw" if msg.direction == "host" else "host", key=KEY)
    assert other.feed(frame) == [] and other.counters.unknown_id == 1
    arb, payload = to_can(msg.name, seq, **fields)
    assert arb == CAN_BASE_ID + msg.id and len(payload) == 1 + msg.size <= 8
    assert CanDecoder(key=KEY).decode(arb, payload) == want


@given(stream=streams, cuts=st.lists(st.integers(0, 2000), max_size=8))
def test_the_parser_never_raises_and_counts_every_frame_once(stream, cuts):
    whole = Parser(key=KEY)
    frames = whole.feed(stream)
    c = whole.counters
    assert c.ok == len(frames) and c.ok + c.rejected == _frames_in(stream)
    chunked = Parser(key=KEY)  # how the bytes arrive does not matter
    assert [f for chunk in _chunks(stream, cuts) for f in chunked.feed(chunk)] == frames
    assert chunked.counters == c
    host = Parser(accept_direction="host", key=KEY)
    assert all(BY_NAME[f.name].direction == "host" for f in host.feed(stream))


@given(stream=streams)
def test_every_accepted_frame_encodes_back_to_its_bytes_and_is_in_the_window(stream):
    p = Parser(key=KEY)
    last = None
    for piece in _pieces(stream):
        got = p.feed(piece)
        assert len(got) <= 1
        for f in got:
            assert encode(f.name, f.seq, KEY, **f.fields) == piece
            if last is not None and not BY_NAME[f.name].hello:
                assert 1 <= (f.seq - last) % 256 <= 127
            last = f.seq


@settings(max_examples=40)  # each example tries all 256 distances
@given(first=messages(kinds=NUMBERED), second=messages(kinds=NUMBERED))
def test_the_window_admits_exactly_the_newer_seqs_within_127(first, second):
    for d in range(256):
        later = (second[0], (first[1] + d) % 256, second[2])
        admitted = 1 <= d <= 127
        assert len(Parser(key=KEY).feed(_frame(first) + _frame(later))) == 1 + admitted
        dec = CanDecoder(key=KEY)
        assert dec.decode(*to_can(first[0], first[1], **first[2])) is not None
        assert (dec.decode(*to_can(later[0], later[1], **later[2])) is not None) == admitted


@given(garbage=streams, seq=st.integers(0, 0xFF), msgs=st.lists(messages(kinds=NUMBERED), max_size=10))
def test_the_parser_resynchronises_after_garbage(garbage, seq, msgs):
    """A frame that directly follows garbage may merge with it and be lost, never the next one;
    a hello restarts the sequence window whatever the garbage did to it."""
    numbered = [(name, (seq + 1 + k) % 256, fields) for k, (name, _, fields) in enumerate(msgs)]
    hello = (HELLO.name, seq, {f: 0 for f, _ in HELLO.fields})
    stream = garbage + _frame(hello) + _frame(hello) + b"".join(map(_frame, numbered))
    got = Parser(key=KEY).feed(stream)
    want = [Frame(*hello)] + [Frame(*m) for m in numbered]
    assert got[-len(want):] == want


records = st.lists(st.one_of(messages().map(lambda m: to_can(*m[:2], **m[2])),
                             st.tuples(st.integers(0, 0x1FFFFFFF), st.binary(max_size=16)),
                             st.tuples(st.integers(CAN_BASE_ID, CAN_BASE_ID + 0x7F), st.binary(max_size=9))),
                   max_size=30)


@given(frames=records)
def test_the_can_decoder_never_raises_and_accepts_only_what_packs_back(frames):
    dec = CanDecoder(key=KEY)
    for arb, data in frames:
        f = dec.decode(arb, data)
        if f is not None:
            assert to_can(f.name, f.seq, **f.fields) == (arb, data)
    assert dec.counters.ok + dec.counters.rejected == len(frames)


@given(garbage=records, seq=st.integers(0, 0xFF), msgs=st.lists(messages(kinds=NUMBERED), max_size=10))
def test_the_can_decoder_resynchronises_on_a_hello(garbage, seq, msgs):
    dec = CanDecoder(key=KEY)
    for arb, data in garbage:
        dec.decode(arb, data)
    hello = (HELLO.name, seq, {f: 0 for f, _ in HELLO.fields})
    numbered = [hello] + [(name, (seq + 1 + k) % 256, fields) for k, (name, _, fields) in enumerate(msgs)]
    assert [dec.decode(*to_can(n, s, **f)) for n, s, f in numbered] == [Frame(*m) for m in numbered]
