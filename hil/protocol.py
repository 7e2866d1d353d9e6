"""Python codec of the firmware link, built from :data:`codegen.protocol.SCHEMA`.

``encode`` makes one serial frame, :class:`Parser` takes a byte stream back to
messages, counting every rejected frame by reason and resynchronising on the
next delimiter.  :func:`to_can` / :func:`from_can` map the same messages to
classic CAN frames.  See docs/protocol.md.

A session's frames carry their CRC XORed with the session key (the nonce of the
firmware's hello); hellos are sent with key 0.  ``encode(name, seq, key, ...)`` and
``Parser.key`` (None: no session yet) follow that rule.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field

from twsbr.errors import TwsbrError
from twsbr.codegen.protocol import (
    BODY_LEN,
    CAN_BASE_ID,
    COBS_LEN,
    CRC_INIT,
    CRC_XOROUT,
    PAYLOAD_MAX,
    SCHEMA,
    STRUCT,
    TRAILER_MARK,
    WIRE_LEN,
    Message,
)

BY_ID = {m.id: m for m in SCHEMA}
BY_NAME = {m.name: m for m in SCHEMA}
_LAYOUT = {m.name: struct.Struct("<" + "".join(STRUCT[t] for _, t in m.fields)) for m in SCHEMA}
_FIELD_NAMES = {m.name: tuple(f for f, _ in m.fields) for m in SCHEMA}
# id, seq, payload, zero padding to BODY_LEN: the whole frame body in one pack
_BODY = {m.name: (struct.Struct(f"<BB{_LAYOUT[m.name].format[1:]}{BODY_LEN - 2 - m.size}x"), _FIELD_NAMES[m.name]) for m in SCHEMA}


class ProtocolError(TwsbrError, ValueError):
    """A message cannot be encoded (unknown name, missing field, value out of range)."""


@dataclass(frozen=True)
class Frame:
    """One decoded message."""

    name: str
    seq: int
    fields: dict

    def __getitem__(self, key: str):
        return self.fields[key]


_BIT_REVERSED = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def crc16_x25(data: bytes) -> int:
    """CRC-16/X-25: reflected polynomial 0x1021, init and xorout 0xFFFF.

    A reflected CRC is the plain one over bit-reversed bytes with the result
    reversed, so this runs :func:`binascii.crc_hqx` (CRC-CCITT, in C) on the
    reversed bytes; the firmware computes it bitwise, to keep tables out of flash.
    """
    r = binascii.crc_hqx(bytes(data).translate(_BIT_REVERSED), CRC_INIT)
    return ((_BIT_REVERSED[r & 0xFF] << 8) | _BIT_REVERSED[r >> 8]) ^ CRC_XOROUT


def cobs_encode(body: bytes) -> bytes:
    """COBS: each zero-free block is prefixed by its length + 1 (bodies here are < 254 bytes)."""
    if len(body) >= 254:
        raise ProtocolError(f"COBS body of {len(body)} bytes: this codec handles bodies below 254")
    return b"".join(bytes((len(block) + 1,)) + block for block in body.split(b"\0"))


def cobs_decode(enc: bytes) -> bytes | None:
    """Decode COBS; None if the code chain is invalid."""
    out = bytearray(enc)
    i, n = 0, len(out)
    while i < n:
        code = out[i]
        if code == 0 or i + code > n:
            return None
        if code == 0xFF:
            return _cobs_decode_long(enc)
        out[i] = 0  # each code byte after the first stands for a zero of the body
        i += code
    return bytes(out[1:])


def _cobs_decode_long(enc: bytes) -> bytes | None:
    """Decode COBS with 254-byte blocks (code 0xFF: no zero follows the block)."""
    out = bytearray()
    i, n = 0, len(enc)
    while i < n:
        code = enc[i]
        if code == 0 or i + code > n:
            return None
        out += enc[i + 1 : i + code]
        i += code
        if code < 0xFF and i < n:
            out.append(0)
    return bytes(out)


def _trailer(crc: int) -> bytes:
    return bytes((TRAILER_MARK | (crc & 0x3F), TRAILER_MARK | ((crc >> 6) & 0x3F), TRAILER_MARK | ((crc >> 12) & 0x0F)))


def _untrailer(t: bytes) -> int | None:
    if (t[0] & 0xC0) != TRAILER_MARK or (t[1] & 0xC0) != TRAILER_MARK or (t[2] & 0xF0) != TRAILER_MARK:
        return None
    return (t[0] & 0x3F) | ((t[1] & 0x3F) << 6) | ((t[2] & 0x0F) << 12)


def payload(name: str, values: dict) -> bytes:
    """Pack a message's fields (little-endian), checking names and ranges."""
    msg = BY_NAME.get(name)
    if msg is None:
        raise ProtocolError(f"unknown message {name!r}; expected one of {', '.join(BY_NAME)}")
    try:
        if len(values) != len(msg.fields):
            raise KeyError
        return _LAYOUT[name].pack(*[values[f] for f, _ in msg.fields])
    except (KeyError, TypeError):
        missing = [f for f, _ in msg.fields if f not in values]
        extra = sorted(set(values) - {f for f, _ in msg.fields})
        raise ProtocolError(f"{name}: fields {[f for f, _ in msg.fields]} expected; missing {missing}, unknown {extra}") from None
    except struct.error as exc:
        raise ProtocolError(f"{name}: a field is out of range for its type ({exc}): {values}") from None


def encode(name: str, seq: int, key: int = 0, /, **values) -> bytes:
    """One serial frame: COBS body, CRC trailer (XORed with the session ``key``, but a hello's), delimiter."""
    try:
        body_layout, order = _BODY[name]
        if len(values) != len(order):
            raise KeyError
        body = body_layout.pack(BY_NAME[name].id, seq & 0xFF, *[values[f] for f in order])
    except (KeyError, TypeError, struct.error):
        payload(name, values)  # raises the ProtocolError that names what is wrong
        raise
    enc = cobs_encode(body)
    return enc + _trailer(crc16_x25(enc) ^ (0 if BY_NAME[name].hello else key & 0xFFFF)) + b"\0"


def decode_fields(msg: Message, data: bytes) -> dict:
    return dict(zip(_FIELD_NAMES[msg.name], _LAYOUT[msg.name].unpack_from(data)))


class SeqWindow:
    """Accept a sequence number only if newer than the last (mod 256, window of 127); a
    hello message (:attr:`Message.hello`) restarts the window."""

    def __init__(self) -> None:
        self.last: int | None = None

    def accept(self, seq: int, msg: Message) -> bool:
        if msg.hello:
            self.last = None
        if self.last is not None and not 1 <= ((seq - self.last) & 0xFF) <= 127:
            return False
        self.last = seq
        return True


@dataclass
class Counters:
    ok: int = 0
    bad_length: int = 0  # frame between delimiters not WIRE_LEN bytes
    bad_trailer: int = 0  # CRC trailer marker bits wrong
    bad_crc: int = 0
    bad_cobs: int = 0
    unknown_id: int = 0
    bad_padding: int = 0  # bytes after the payload not zero
    stale_seq: int = 0  # replayed or out of order
    bad_session: int = 0  # a hello sent with the session key, or another frame without it (or before a session)

    @property
    def rejected(self) -> int:
        return (self.bad_length + self.bad_trailer + self.bad_crc + self.bad_cobs + self.unknown_id + self.bad_padding
                + self.stale_seq + self.bad_session)

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["rejected"] = self.rejected
        return d


@dataclass
class Parser:
    """Byte stream -> frames.  Never raises on input: every bad frame is counted.  ``key`` is the
    session's (None before one: only hellos are accepted)."""

    accept_direction: str | None = None  # "fw" or "host": reject messages of the other direction
    key: int | None = None
    counters: Counters = field(default_factory=Counters)
    window: SeqWindow = field(default_factory=SeqWindow)
    _buf: bytearray = field(default_factory=bytearray)
    _overflow: bool = False

    def feed(self, data: bytes) -> list[Frame]:
        out = []
        parts = bytes(data).split(b"\0")
        tail = parts.pop()  # no delimiter after it: the frame continues in the next chunk
        for part in parts:
            if self._buf or self._overflow:
                frame = None if self._overflow or len(self._buf) + len(part) > WIRE_LEN else bytes(self._buf) + part
                self._buf.clear()
                self._overflow = False
            elif part:
                frame = part
            else:
                continue  # back-to-back delimiters
            f = self._frame(frame)
            if f is not None:
                out.append(f)
        if len(self._buf) + len(tail) > WIRE_LEN:
            self._overflow = True
        else:
            self._buf += tail
        return out

    def _frame(self, frame: bytes | None) -> Frame | None:
        c = self.counters
        if frame is None or len(frame) != WIRE_LEN:
            c.bad_length += 1
            return None
        crc = _untrailer(frame[COBS_LEN:])
        if crc is None:
            c.bad_trailer += 1
            return None
        enc = frame[:COBS_LEN]
        computed = crc16_x25(enc)
        keyed = self.key is not None and crc == computed ^ self.key
        if crc != computed and not keyed:  # damaged, or of another session
            c.bad_crc += 1
            return None
        body = cobs_decode(enc)
        if body is None or len(body) != BODY_LEN:
            c.bad_cobs += 1
            return None
        msg = BY_ID.get(body[0])
        if msg is None or (self.accept_direction and msg.direction != self.accept_direction):
            c.unknown_id += 1
            return None
        if any(body[2 + msg.size :]):
            c.bad_padding += 1
            return None
        if keyed == msg.hello:
            c.bad_session += 1
            return None
        if not self.window.accept(body[1], msg):
            c.stale_seq += 1
            return None
        c.ok += 1
        return Frame(msg.name, body[1], decode_fields(msg, body[2:]))


# --------------------------------------------------------------------------
# CAN mapping
# --------------------------------------------------------------------------
def to_can(name: str, seq: int, **values) -> tuple[int, bytes]:
    """(arbitration id, data) of a message on classic CAN: id = CAN_BASE_ID + message id."""
    data = bytes((seq & 0xFF,)) + payload(name, values)
    assert len(data) <= 1 + PAYLOAD_MAX
    return CAN_BASE_ID + BY_NAME[name].id, data


@dataclass
class CanDecoder:
    """CAN frames -> messages with the same id, length and sequence checks as :class:`Parser`."""

    accept_direction: str | None = None
    key: int | None = None  # the session's: CAN frames carry no key, but before a session only hellos pass
    counters: Counters = field(default_factory=Counters)
    window: SeqWindow = field(default_factory=SeqWindow)

    def decode(self, arbitration_id: int, data: bytes) -> Frame | None:
        c = self.counters
        msg = BY_ID.get(arbitration_id - CAN_BASE_ID)
        if msg is None or (self.accept_direction and msg.direction != self.accept_direction):
            c.unknown_id += 1
            return None
        if len(data) != 1 + msg.size:
            c.bad_length += 1
            return None
        if self.key is None and not msg.hello:
            c.bad_session += 1
            return None
        if not self.window.accept(data[0], msg):
            c.stale_seq += 1
            return None
        c.ok += 1
        return Frame(msg.name, data[0], decode_fields(msg, data[1:]))
