"""The link codec: both parsers (Python, and C under ASan + UBSan) against 10^5+
corrupted, truncated, replayed and random frames.

Guaranteed detection (docs/protocol.md): every burst of up to 16 bits in UART bit
order (LSB first) inside a frame, because the CRC-16/X-25 covers the bytes as
they travel and the frame length is fixed; every truncation; every replayed or
out-of-order sequence number.  Random garbage is only probabilistically
rejected: the rate is measured and put beside the theoretical one.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from twsbr.codegen.build import build_host_program
from twsbr.codegen.protocol import CAN_BASE_ID, CRC_INIT, CRC_POLY_REFLECTED, CRC_XOROUT, SCHEMA, WIRE_LEN
from twsbr.hil.protocol import (BY_NAME, CanDecoder, Parser, ProtocolError, _trailer, cobs_decode, cobs_encode, crc16_x25, encode,
                                to_can)

ROOT = Path(__file__).resolve().parent.parent
HOST_MSGS = [m for m in SCHEMA if m.direction == "host"]
NUMBERED = [m for m in HOST_MSGS if not m.hello]  # a hello restarts the sequence window: tested on its own
KEY = 0x5A3C  # the session key of the streams below (a hello's nonce); both parsers are in that session


@pytest.fixture(scope="module")
def c_parser(tmp_path_factory):
    out = tmp_path_factory.mktemp("fuzz") / "parser_fuzz"
    return build_host_program(ROOT / "firmware/generated", [ROOT / "tests/c/parser_fuzz.c"], out, sanitize=True,
                              defines=("TWSBR_PROTO_ALL",))


def _c_feed(exe, data, can: bool = False, key: int | None = KEY):
    """Run the C parser on ``data`` (bytes, or a list of chunks each run fresh: its
    counters saturate at 0xFFFF, so big inputs go in pieces and the counts are summed), in a
    session with ``key`` (None: before any session)."""
    if isinstance(data, list):
        frames, total = [], None
        for chunk in data:
            f, c = _c_feed(exe, chunk, can, key)
            frames += f
            total = c if total is None else {k: total[k] + c[k] for k in c}
        return frames, total
    args = (["can"] if can else []) + ([str(key)] if key is not None else [])
    proc = subprocess.run([str(exe)] + args, input=data, capture_output=True, timeout=120)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr.decode()[-3000:]
    frames, counters = [], None
    for line in proc.stdout.decode().splitlines():
        parts = line.split()
        if parts[0] == "F":
            frames.append((int(parts[1]), int(parts[2]), parts[3]))
        else:
            keys = ("ok", "bad_length", "bad_trailer", "bad_crc", "bad_cobs", "unknown_id", "bad_padding", "stale_seq",
                    "bad_session", "rejected")
            counters = dict(zip(keys, map(int, parts[1:])))
    return frames, counters


def _random_message(rng, seq, kinds=NUMBERED):
    m = kinds[rng.integers(len(kinds))]
    fields = {}
    for name, typ in m.fields:
        lo, hi = {"u8": (0, 256), "u16": (0, 65536), "i16": (-32768, 32768)}[typ]
        fields[name] = int(rng.integers(lo, hi))
    return m.name, seq, fields


def _key(name, seq, fields):
    """What both parsers report of a frame: id, seq, payload bytes (7, zero padded)."""
    arb, data = to_can(name, seq, **fields)
    return (arb - CAN_BASE_ID, seq, data[1:].ljust(7, b"\0").hex())


def _burst(frame: bytes, rng) -> bytes:
    """Flip a burst of 1..16 bits (first and last flipped) in UART bit order, inside the frame's 13 bytes."""
    nbits = WIRE_LEN * 8
    length = int(rng.integers(1, 17))
    start = int(rng.integers(0, nbits - length + 1))
    pattern = [1] + [int(b) for b in rng.integers(0, 2, max(0, length - 2))] + ([1] if length > 1 else [])
    buf = bytearray(frame)
    for i, bit in enumerate(pattern):
        if bit:
            pos = start + i
            buf[pos // 8] ^= 1 << (pos % 8)
    return bytes(buf)


def test_codec_round_trip_and_layout():
    for m in SCHEMA:
        fields = {f: {"u8": 200, "u16": 54321, "i16": -1234}[t] for f, t in m.fields}
        frame = encode(m.name, 77, KEY, **fields)
        assert len(frame) == WIRE_LEN + 1 and frame[-1] == 0 and 0 not in frame[:-1]
        p = Parser(key=KEY)
        (got,) = p.feed(frame)
        assert got.name == m.name and got.seq == 77 and got.fields == fields
        arb, data = to_can(m.name, 5, **fields)
        assert arb == CAN_BASE_ID + m.id and len(data) <= 8
    assert cobs_decode(cobs_encode(b"\x00\x01\x00\x00\xff")) == b"\x00\x01\x00\x00\xff"
    assert crc16_x25(b"123456789") == 0x906E  # the CRC-16/X-25 check value


def _crc16_x25_bitwise(data: bytes) -> int:
    """The definition: reflected polynomial 0x1021, init and xorout 0xFFFF, bit by bit."""
    crc = CRC_INIT
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ CRC_POLY_REFLECTED if crc & 1 else crc >> 1
    return crc ^ CRC_XOROUT


def test_crc_and_cobs_agree_with_their_definitions():
    rng = np.random.default_rng(7)
    for n in list(range(0, 40)) + [300] * 5:
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert crc16_x25(data) == _crc16_x25_bitwise(data)
        body = bytes(b if rng.random() < 0.7 else 0 for b in data[:253])
        assert cobs_decode(cobs_encode(body)) == body
    # a 254-byte zero-free run is one 0xFF block, not followed by a zero
    assert cobs_decode(b"\xff" + bytes(range(1, 255)) + b"\x02\x07") == bytes(range(1, 255)) + b"\x07"
    for bad in (b"\x00\x01", b"\x05\x01\x02", b"\x02", b"\xff\x01"):  # a zero code, codes beyond the end
        assert cobs_decode(bad) is None


def test_encode_rejects_bad_fields():
    with pytest.raises(ProtocolError, match="unknown message 'warp'"):
        encode("warp", 0)
    with pytest.raises(ProtocolError, match="missing \\['psi'"):
        encode("state_a", 0, theta=1)
    with pytest.raises(ProtocolError, match="out of range"):
        encode("state_a", 0, theta=40000, psi=0, dtheta=0)


def _corruption_stream(rng, trials: int):
    """valid, corrupted, valid, ... with an extra delimiter after each corrupted frame."""
    stream, valid, corrupted = bytearray(), [], []
    seq = 0
    for k in range(trials):
        name, s, f = _random_message(rng, seq)
        stream += encode(name, s, KEY, **f)
        valid.append(_key(name, s, f))
        name, s, f = _random_message(rng, (seq + 1) & 0xFF)
        kind = k % 4
        frame = encode(name, s, KEY, **f)
        if kind < 3:  # burst inside the frame
            bad = _burst(frame[:-1], rng) + b"\0"
        else:  # truncated at a random point
            bad = frame[: int(rng.integers(1, WIRE_LEN))] + b"\0"
        stream += bad + b"\0"
        corrupted.append(_key(name, s, f))
        seq = (seq + 2) & 0xFF
    return bytes(stream), valid, corrupted


def test_every_burst_and_truncation_is_rejected_by_both_parsers(c_parser):
    rng = np.random.default_rng(2026)
    chunks = [_corruption_stream(rng, 20_000) for _ in range(3)]  # 60k corrupted frames + 60k valid ones
    trials = 60_000
    valid = [k for _, v, _ in chunks for k in v]
    py = Parser(key=KEY)
    py_frames = []
    for stream, _, _ in chunks:
        py.window.last = None  # each chunk starts its own sequence, like a fresh C parser
        py_frames += [(BY_NAME[f.name].id, f.seq, _key(f.name, f.seq, f.fields)[2]) for f in py.feed(stream)]
    c_frames, c_count = _c_feed(c_parser, [stream for stream, _, _ in chunks])
    for frames, rejected, label in ((py_frames, py.counters.rejected, "python"), (c_frames, c_count["rejected"], "C")):
        assert frames == valid, f"{label}: accepted {len(frames)} frames, expected exactly the {len(valid)} valid ones"
        assert rejected >= trials, f"{label}: only {rejected} rejections counted for {trials} corrupted frames"
    assert c_count["ok"] == py.counters.ok == trials
    assert c_count["bad_crc"] == py.counters.bad_crc and c_count["bad_length"] == py.counters.bad_length


def test_replayed_and_out_of_order_frames_are_rejected(c_parser):
    rng = np.random.default_rng(5)
    stream, expected, replays = bytearray(), [], 0
    seq = 0
    for k in range(20_000):
        name, s, f = _random_message(rng, seq)
        frame = encode(name, s, KEY, **f)
        stream += frame
        expected.append(_key(name, s, f))
        if k % 2 == 0:
            stream += frame  # replay
            replays += 1
        else:
            old = (seq - int(rng.integers(1, 100))) & 0xFF
            n2, s2, f2 = _random_message(rng, old)
            stream += encode(n2, s2, KEY, **f2)  # out of order
            replays += 1
        seq = (seq + 1) & 0xFF
    py = Parser(key=KEY)
    got = [_key(f.name, f.seq, f.fields) for f in py.feed(bytes(stream))]
    c_frames, c_count = _c_feed(c_parser, bytes(stream))
    assert got == expected and c_frames == expected
    assert py.counters.stale_seq == replays == c_count["stale_seq"]


def test_random_garbage_false_accept_rate(c_parser):
    """Random frames of 13 non-zero bytes: measured pass rates of each check beside theory."""
    rng = np.random.default_rng(11)
    n = 300_000
    raw = rng.integers(1, 256, size=(n, WIRE_LEN), dtype=np.uint8)
    stream = np.concatenate([raw, np.zeros((n, 1), dtype=np.uint8)], axis=1)
    _, c = _c_feed(c_parser, [stream[i : i + 50_000].tobytes() for i in range(0, n, 50_000)])
    p_markers = (64 / 255) ** 2 * (16 / 255)
    measured_markers = 1 - c["bad_trailer"] / n
    assert abs(measured_markers - p_markers) < 5 * np.sqrt(p_markers / n)
    # frames whose markers are right: only the CRC (2^-16) and the structure stand in the way
    m = 1_000_000
    big = np.concatenate([rng.integers(1, 256, size=(m, 13), dtype=np.uint8), np.zeros((m, 1), dtype=np.uint8)], axis=1)
    big[:, 10] = 0x40 | rng.integers(0, 64, m, dtype=np.uint8)
    big[:, 11] = 0x40 | rng.integers(0, 64, m, dtype=np.uint8)
    big[:, 12] = 0x40 | rng.integers(0, 16, m, dtype=np.uint8)
    frames, c2 = _c_feed(c_parser, [big[i : i + 50_000].tobytes() for i in range(0, m, 50_000)])
    crc_pass = (m - c2["bad_crc"] - c2["bad_trailer"]) / m
    assert c2["bad_trailer"] == 0
    # CRC alone passes about 2^-16 of random frames (Poisson 5 sigma band)
    lam = m * 2**-16
    assert abs(crc_pass * m - lam) < 5 * np.sqrt(lam) + 1
    # the theoretical overall rate: markers x CRC x structure (COBS to 9 bytes, a host id, zero padding)
    rows = rng.integers(1, 256, size=(200_000, 10), dtype=np.uint8)
    structural = sum(
        1
        for r in rows
        if (b := cobs_decode(bytes(r))) is not None and len(b) == 9 and b[0] in {x.id for x in HOST_MSGS}
        and not any(b[2 + next(x.size for x in HOST_MSGS if x.id == b[0]):])
    ) / len(rows)
    theoretical = p_markers * 2**-16 * max(structural, 1 / len(rows))
    measured = c["ok"] / n
    print(f"\nrandom garbage: {c['ok']} of {n} accepted (measured {measured:.2e}); "
          f"theoretical <= {theoretical:.2e} per frame (markers {p_markers:.2e} x CRC 2^-16 x structure {structural:.2e}); "
          f"CRC-only pass {crc_pass:.2e} vs 2^-16 = {2**-16:.2e}")
    assert c["ok"] == 0 and len(frames) <= c2["ok"]
    assert theoretical < 4.5e-12  # < 1 false frame per year of garbage at 1 Mbaud (docs/protocol.md)


def test_can_mapping_rejects_bad_frames(c_parser):
    rng = np.random.default_rng(9)
    recs, expected = bytearray(), []
    dec = CanDecoder(key=KEY)
    py_got = []
    seq = 0
    for k in range(20_000):
        name, s, f = _random_message(rng, seq)
        arb, data = to_can(name, s, **f)
        variants = [(arb, data, True)]
        variants.append((arb, data[: max(0, len(data) - 1)], False))  # truncated
        variants.append((0x7FF, data, False))  # unknown id
        variants.append((arb, data, False))  # replay
        for a, d, ok in variants:
            recs += bytes((a & 0xFF, a >> 8, len(d))) + d.ljust(8, b"\0")
            g = dec.decode(a, d)
            if g is not None:
                py_got.append(_key(g.name, g.seq, g.fields))
        expected.append(_key(name, s, f))
        seq = (seq + 1) & 0xFF
    rec = 11 * 4 * 5_000
    frames, c = _c_feed(c_parser, [bytes(recs[i : i + rec]) for i in range(0, len(recs), rec)], can=True)
    assert frames == expected and py_got == expected
    assert c["rejected"] == 3 * 20_000 == dec.counters.rejected


def test_parsers_never_crash_on_arbitrary_bytes(c_parser):
    """10^5 frames' worth of bytes with random zero density: counted, never raised."""
    rng = np.random.default_rng(3)
    parts = []
    for density in (0.0, 0.01, 0.07, 0.3, 0.9):
        b = rng.integers(0, 256, 300_000, dtype=np.uint8)
        b[rng.random(b.size) < density] = 0
        parts.append(b.tobytes())
    data = b"".join(parts)
    p = Parser(key=KEY)
    p.feed(data)
    _, c = _c_feed(c_parser, data)
    assert c["ok"] == p.counters.ok and c["rejected"] == min(0xFFFF, p.counters.rejected)
    assert p.counters.rejected > 0


def test_a_hello_restarts_the_sequence_window_in_both_parsers(c_parser):
    """A harness restarted against a running firmware numbers from 0 again: its hello (the mode
    message) is accepted whatever its number, and so are the numbers that follow it."""
    hello = next(m for m in HOST_MSGS if m.hello)
    frames = [encode("arm", s, KEY, arm=0) for s in range(100, 110)]  # the window is now at 109
    frames += [encode("arm", 5, KEY, arm=0)]  # out of order: rejected
    frames += [encode(hello.name, 0, mode=0, nonce=KEY), encode("arm", 1, KEY, arm=0), encode("arm", 2, KEY, arm=0)]
    frames += [encode(hello.name, 0, KEY, mode=0, nonce=KEY)]  # a repeated hello is a new start too (never keyed)
    stream = b"".join(frames)
    py = Parser(key=KEY)
    got = [(f.name, f.seq) for f in py.feed(stream)]
    want = [("arm", s) for s in range(100, 110)] + [("mode", 0), ("arm", 1), ("arm", 2), ("mode", 0)]
    assert got == want and py.counters.stale_seq == 1
    c_frames, c_count = _c_feed(c_parser, stream)
    assert [(i, s) for i, s, _ in c_frames] == [(BY_NAME[n].id, s) for n, s in want] and c_count["stale_seq"] == 1


def test_frames_of_another_session_are_refused_by_both_parsers(c_parser):
    """The session key (docs/protocol.md): in a session with KEY, a frame keyed with another
    session's key fails the CRC, a frame sent without a key (of no session) and a hello sent with
    one are refused as bad_session; a hello without a key passes, as do the session's frames.
    Before any session only hellos pass; a CAN decoder likewise (CAN frames carry no key)."""
    other = KEY ^ 0x0101
    stream = (encode("arm", 1, KEY, arm=1) + encode("arm", 2, other, arm=1) + encode("arm", 3, arm=1)
              + encode("mode", 4, mode=2, nonce=KEY) + encode("arm", 5, KEY, arm=0))
    body = encode("mode", 6, mode=2, nonce=1)[:10]  # a hello with its CRC keyed: refused
    stream += body + _trailer(crc16_x25(body) ^ KEY) + b"\0"
    want = [("arm", 1), ("mode", 4), ("arm", 5)]
    py = Parser(key=KEY)
    assert [(f.name, f.seq) for f in py.feed(stream)] == want
    assert (py.counters.bad_crc, py.counters.bad_session) == (1, 2)
    c_frames, c = _c_feed(c_parser, stream)
    assert [(i, s) for i, s, _ in c_frames] == [(BY_NAME[n].id, s) for n, s in want]
    assert (c["bad_crc"], c["bad_session"]) == (1, 2)
    # no session yet: only the hello (keyed frames fail the CRC, the one without a key is of no session)
    py = Parser()
    assert [(f.name, f.seq) for f in py.feed(stream)] == [("mode", 4)]
    assert (py.counters.bad_crc, py.counters.bad_session) == (4, 1)
    c_frames, c = _c_feed(c_parser, stream, key=None)
    assert [(i, s) for i, s, _ in c_frames] == [(BY_NAME["mode"].id, 4)] and (c["bad_crc"], c["bad_session"]) == (4, 1)
    dec = CanDecoder()
    assert dec.decode(*to_can("arm", 1, arm=1)) is None and dec.counters.bad_session == 1
    assert dec.decode(*to_can("mode", 2, mode=2, nonce=KEY)).name == "mode"
