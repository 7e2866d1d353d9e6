"""The estimator's period as code: one integer arithmetic, written three ways.

A *row* computes ``inc = floor((sum_t k_t O_t + 2^31) / 2^32)`` exactly, with int32 and int16
operands ``O_t`` and integer constants ``k_t`` (codegen/estimator.py chooses them), and puts it in
a filter state (``X_i = inc`` or ``X_i += inc``) or an output.  The operands of the filter rows are
taken once a period, before any row writes a state, into an *operand block* of uint32 slots with an
offset: ``X_j + 2^31`` (``+ sigma (v << p)`` for a relation's difference, exact) or ``v + 2^15`` for
an int16 input, so that every byte product is unsigned (the AVR's plain MUL, no sign fix-ups); the
offsets' share ``-k 2^31`` is in the row's initial constant ``c0``.  The output rows read the new
states (``X_j + 2^31``, or without its low byte ``floor(X_j / 2^8) + 2^23``) and the encoder
counters.  Everything is computed modulo 2^64, which is exact for ``inc``: the accumulator's bytes
4..7, proven inside int32 by the generator.

* :func:`c_step`: straight-line C, ``y += k * o`` in ``uint64_t`` (any C99 target);
* :func:`avr_step`: straight-line AVR assembly with immediate constants (the speed form): each
  nonzero byte ("digit") of ``|k|`` times the operand's bytes, a row of ``bytes + 1`` bytes formed
  with MUL / MOVW / ADD and added to (``k < 0``: subtracted from) the eight-byte accumulator at the
  digit's position, the block built and the states written in the same code; no branch, so its
  cycle count is a constant (:func:`avr_cycles`);
* :func:`table_bytes`: the rows as a byte table (flash on AVR) for the size form's loop, which
  adds each position's products at the bottom of an accumulator that moves up a byte per position.

All of them give the same states and outputs, bit for bit (tests/test_estimator.py).
"""

from __future__ import annotations

from dataclasses import dataclass

ACC_BYTES = 8
FRAC_BYTES = 4  # inc = the accumulator's bytes 4..7
MASK64 = (1 << 64) - 1
# the AVR code's registers: accumulator r18..r25, operand bytes r2..r5, the row r6..r9 (+ r1),
# the digit r16 (LDI needs r16..r31), a zero r17, 0x80 in r10 (the offset of a top byte);
# Y = the states, Z = the inputs and then the operand block, X = the block and then the outputs
ACC = tuple(f"r{18 + i}" for i in range(ACC_BYTES))
OPR = ("r2", "r3", "r4", "r5")
ROW = ("r6", "r7", "r8", "r9")
DIGIT, ZERO, TOP = "r16", "r17", "r10"
SAVED = ("r2", "r3", "r4", "r5", "r6", "r7", "r8", "r9", "r10", "r12", "r13", "r14", "r15", "r16", "r17", "r28", "r29")


@dataclass(frozen=True)
class Slot:
    """A uint32 slot of the operand block: ``X_state + 2^31 + sigma (v_input << shift)`` (an int32
    operand), or ``v_input + 2^15`` (an int16 one: ``state`` None)."""

    doc: str
    state: int | None
    input: int | None
    sigma: int = 0
    shift: int = 0

    @property
    def bytes(self) -> int:
        return 4 if self.state is not None else 2


@dataclass(frozen=True)
class Term:
    """``k`` times a block slot, or (output rows) a state as the filter rows left it, ``skip`` low
    bytes left out."""

    k: int
    slot: int | None = None
    state: int | None = None
    skip: int = 0
    width: int = 4  # bytes of the operand before the skip (the slot's, or 4 for a state)

    @property
    def bytes(self) -> int:
        return self.width - self.skip

    @property
    def offset_value(self) -> int:
        """The operand's offset: 2^31 (int32), 2^23 (an int32 without its low byte), 2^15 (int16)."""
        return 1 << (8 * self.bytes - 1)


@dataclass(frozen=True)
class Row:
    name: str  # a comment
    terms: tuple[Term, ...]
    state: int | None = None  # the state it updates (None: an output)
    delta: bool = False  # X_state += inc, else X_state = inc

    @property
    def c0(self) -> int:
        """The initial accumulator: the rounding half less the operands' offsets, modulo 2^64."""
        return ((1 << (8 * FRAC_BYTES - 1)) - sum(t.k * t.offset_value for t in self.terms)) & MASK64


@dataclass(frozen=True)
class Program:
    """A period of the estimator: the operand block, the filter rows (in order), the output rows.
    ``inputs``: the int16 inputs' C names, in the order of the ``in[]`` array."""

    slots: tuple[Slot, ...]
    rows: tuple[Row, ...]
    outputs: tuple[Row, ...]
    inputs: tuple[str, ...]
    n_states: int


def digits_of(k: int) -> list[tuple[int, int]]:
    """``|k|`` in base 256: its nonzero digits as ``(byte position, value)``."""
    out, a, pos = [], abs(k), 0
    while a:
        if a & 0xFF:
            out.append((pos, a & 0xFF))
        a >>= 8
        pos += 1
    return out


def byte_products(p: Program) -> int:
    """8 x 8-bit products of a period on AVR (a digit times each byte of its operand)."""
    return sum(len(digits_of(t.k)) * t.bytes for r in p.rows + p.outputs for t in r.terms)


# --------------------------------------------------------------------------
# portable C
# --------------------------------------------------------------------------
def c_slot(s: Slot) -> str:
    """The slot's value as a C expression of ``z[]`` and ``in[]``."""
    if s.state is None:
        return f"(uint32_t)(uint16_t)((uint16_t)in[{s.input}] + 0x8000u)"
    expr = f"(uint32_t)z[{s.state}] + 0x80000000u"
    if s.input is not None:
        expr += f" {'+' if s.sigma > 0 else '-'} ((uint32_t)(int32_t)in[{s.input}] << {s.shift}u)"
    return expr


def c_operand(t: Term) -> str:
    """The term's operand as a C expression of the block ``o[]`` and the states ``z[]``."""
    if t.slot is not None:
        return f"o[{t.slot}]"
    base = f"((uint32_t)z[{t.state}] + 0x80000000u)"
    return f"({base} >> {8 * t.skip}u)" if t.skip else base


def _c_row(row: Row, dest: str) -> list[str]:
    lines = [f"/* {row.name} */", f"y = UINT64_C(0x{row.c0:016X});"]
    for t in row.terms:
        lines.append(f"y {'+=' if t.k > 0 else '-='} UINT64_C({abs(t.k)}) * {c_operand(t)};")
    inc = "(uint32_t)(y >> 32)"
    if row.state is None:
        lines.append(f"{dest} = twsbr_est_i32({inc});")
        return lines
    value = (f"(uint32_t){dest} + " if row.delta else "") + inc
    lines.append(f"{dest} = twsbr_est_i32({value});")
    return lines


def c_step(p: Program) -> list[str]:
    """The body of ``void f(int32_t *z, const int16_t *in, int32_t *out)`` in C99."""
    lines = [f"uint32_t o[{len(p.slots)}];", "uint64_t y;"]
    lines += [f"o[{i}] = {c_slot(s)}; /* {s.doc} */" for i, s in enumerate(p.slots)]
    for r in p.rows:
        lines += _c_row(r, f"z[{r.state}]")
    for k, r in enumerate(p.outputs):
        lines += _c_row(r, f"out[{k}]")
    return lines


# --------------------------------------------------------------------------
# AVR assembly (the speed form)
# --------------------------------------------------------------------------
def _digit_lines(regs: tuple[str, ...], pos: int, d: int, neg: bool) -> list[str]:
    """acc[pos..7] +-= d * (regs as a little-endian unsigned number), modulo 2^64."""
    w = len(regs)
    n = min(w + 1, ACC_BYTES - pos)  # bytes of the row that land inside the accumulator
    if d == 1:  # the operand itself
        row = {c: regs[c] for c in range(min(w, n))}
        out = []
        if n > w:
            n = w
    else:
        out = [f"ldi {DIGIT}, {d}"]
        row = {}
        for b in [b for b in range(w) if b % 2 == 0] + [b for b in range(w) if b % 2 == 1]:
            if b >= n:
                continue
            out.append(f"mul {regs[b]}, {DIGIT}")
            if b % 2 == 0:
                if b + 1 < n:
                    out.append(f"movw {ROW[b]}, r0")
                    row[b], row[b + 1] = ROW[b], ROW[b + 1]
                else:
                    out.append(f"mov {ROW[b]}, r0")
                    row[b] = ROW[b]
            else:
                out.append(f"add {row[b]}, r0")
                if b + 1 < n:
                    if b + 1 in row:
                        out.append(f"adc {row[b + 1]}, r1")
                        c = b + 2
                        while c < n and c in row:
                            out.append(f"adc {row[c]}, {ZERO}")
                            c += 1
                    else:  # the product's high byte is the row's top byte: it takes the carry
                        out.append(f"adc r1, {ZERO}")
                        row[b + 1] = "r1"
    first, chain = ("sub", "sbc") if neg else ("add", "adc")
    for c in range(n):
        out.append(f"{first if c == 0 else chain} {ACC[pos + c]}, {row[c]}")
    for c in range(pos + n, ACC_BYTES):
        out.append(f"{chain} {ACC[c]}, {ZERO}")
    return out


def _avr_row(row: Row, block: dict[int, int]) -> list[str]:
    out = [f"; {row.name}"]
    c0 = row.c0
    out += [f"ldi {ACC[i]}, {(c0 >> (8 * i)) & 0xFF}" for i in range(ACC_BYTES)]
    for t in row.terms:
        regs = OPR[:t.bytes]
        if t.slot is not None:
            out += [f"ldd {r}, Z+{block[t.slot] + i}" for i, r in enumerate(regs)]
        else:  # a new state from Y, its top byte offset by 0x80
            out += [f"ldd {r}, Y+{4 * t.state + t.skip + i}" for i, r in enumerate(regs)]
            out.append(f"eor {regs[-1]}, {TOP}")
        for pos, d in digits_of(t.k):
            out += _digit_lines(regs, pos, d, t.k < 0)
    res = ACC[FRAC_BYTES:FRAC_BYTES + 4]
    if row.state is None:
        return out + [f"st X+, {r}" for r in res]
    q = 4 * row.state
    if row.delta:
        for i, r in enumerate(res):
            out += [f"ldd r0, Y+{q + i}", f"{'add' if i == 0 else 'adc'} {r}, r0"]
    return out + [f"std Y+{q + i}, {r}" for i, r in enumerate(res)]


def _avr_slot(s: Slot, at: int) -> list[str]:
    """Fill one slot of the block at X (post-increment) from the states (Y) and the inputs (Z)."""
    if s.state is None:
        return [f"ldd r2, Z+{2 * s.input}", f"ldd r3, Z+{2 * s.input + 1}", f"eor r3, {TOP}", "st X+, r2", "st X+, r3",
                "adiw r26, 2"]
    out = [f"ldd {OPR[i]}, Y+{4 * s.state + i}" for i in range(4)] + [f"eor r5, {TOP}"]
    if s.input is not None:
        # sigma (v << shift): v sign-extended into r6..r9, shifted by the bits, added at the byte offset
        by, bits = divmod(s.shift, 8)
        out += [f"ldd r6, Z+{2 * s.input}", f"ldd r7, Z+{2 * s.input + 1}", "clr r8", "sbrc r7, 7", "com r8", "mov r9, r8"]
        for _ in range(bits):
            out += ["lsl r6", "rol r7", "rol r8", "rol r9"]
        op, chain = ("add", "adc") if s.sigma > 0 else ("sub", "sbc")
        for i in range(4 - by):
            out.append(f"{op if i == 0 else chain} {OPR[by + i]}, {ROW[i]}")
    return out + [f"st X+, {r}" for r in OPR]


def avr_step(p: Program) -> list[str]:
    """The body of ``void f(int32_t *z, const int16_t *in, uint32_t *block, int32_t *out)``
    (avr-gcc's ABI: r24:r25, r22:r23, r20:r21, r18:r19; r2..r17 and r28:r29 saved)."""
    out = [f"push {r}" for r in SAVED]
    out += ["movw r28, r24", "movw r30, r22", "movw r26, r20", "movw r12, r20", "movw r14, r18", f"clr {ZERO}",
            f"ldi {DIGIT}, 0x80", f"mov {TOP}, {DIGIT}"]
    block, at = {}, 0
    for i, s in enumerate(p.slots):
        block[i] = at
        out += [f"; block[{i}]: {s.doc}"] + _avr_slot(s, at)
        at += 4
    if at > 64:
        raise ValueError(f"an operand block of {at} bytes: LDD reaches 63")
    out += ["movw r30, r12", "movw r26, r14"]  # Z: the block, X: the outputs
    for r in p.rows:
        out += _avr_row(r, block)
    for r in p.outputs:
        out += _avr_row(r, block)
    out += ["clr r1"] + [f"pop {r}" for r in reversed(SAVED)] + ["ret"]
    return out


_CYCLES = {"push": 2, "pop": 2, "movw": 1, "clr": 1, "ldi": 1, "ldd": 2, "mul": 2, "mov": 1, "add": 1, "adc": 1,
           "sub": 1, "sbc": 1, "st": 2, "std": 2, "ret": 4, "eor": 1, "com": 1, "lsl": 1, "rol": 1, "adiw": 2,
           "sbrc": 1}


def avr_cycles(lines: list[str]) -> int:
    """Cycles of the straight-line code on the ATmega328P (datasheet counts; a skip taken costs
    one more, counted as not taken plus one; RET of a 2-byte PC), without the call."""
    return sum(_CYCLES[ln.split()[0]] + (1 if ln.startswith("sbrc") else 0) for ln in lines if not ln.startswith(";"))


# --------------------------------------------------------------------------
# the size form's table
# --------------------------------------------------------------------------
def table_bytes(rows: list[Row], slot_of) -> list[int]:
    """The rows as the size form's loop reads them, by byte position from the top (Horner: the
    accumulator moves up a byte before each position's products are added at its bottom).  Per
    row, for positions 7 down to 0: a count byte ``adds << 4 | subtractions``, then each product
    as ``4 * slot, digit`` (additions first); then ``c0`` (8 bytes, little-endian).  ``slot_of``
    maps a term to its block slot."""
    out: list[int] = []
    for row in rows:
        for pos in range(ACC_BYTES - 1, -1, -1):
            adds = [(slot_of(t), d) for t in row.terms if t.k > 0 for q, d in digits_of(t.k) if q == pos]
            subs = [(slot_of(t), d) for t in row.terms if t.k < 0 for q, d in digits_of(t.k) if q == pos]
            if len(adds) > 15 or len(subs) > 15 or any(4 * s > 255 for s, _ in adds + subs):
                raise ValueError(f"{row.name}: more products at byte {pos} than the table can count")
            out.append(len(adds) << 4 | len(subs))
            for s, d in adds + subs:
                out += [4 * s, d]
        c0 = row.c0
        out += [(c0 >> (8 * i)) & 0xFF for i in range(ACC_BYTES)]
    return out
