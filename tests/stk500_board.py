"""A small STK500v1 responder (what Optiboot on an Arduino Uno speaks) on a pty.

avrdude 7.1 has no dry-run programmer, so the flash path is tested against this:
it answers avrdude's `-c arduino -p m328p` session and keeps the bytes written
to flash, which the test compares with the .hex.
"""

from __future__ import annotations

import os
import select
import threading
import tty

INSYNC, OK, EOP = 0x14, 0x10, 0x20
SIGNATURE = bytes((0x1E, 0x95, 0x0F))  # ATmega328P
FLASH_SIZE = 32 * 1024


class Stk500Board:
    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        self.path = os.ttyname(self.slave)
        self.flash = bytearray(b"\xff" * FLASH_SIZE)
        self.address = 0
        self.commands: list[int] = []
        self._stop = False
        self._buf = bytearray()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def close(self):
        self._stop = True
        self.thread.join(timeout=2)
        os.close(self.master)
        os.close(self.slave)

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            r, _, _ = select.select([self.master], [], [], 0.05)
            if self._stop:
                raise EOFError
            if r:
                try:
                    self._buf += os.read(self.master, 4096)
                except OSError:
                    raise EOFError from None
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def _reply(self, payload: bytes = b"") -> None:
        if self._read(1)[0] != EOP:  # every command ends with Sync_CRC_EOP
            os.write(self.master, bytes((0x15,)))  # Resp_STK_NOSYNC
            return
        os.write(self.master, bytes((INSYNC,)) + payload + bytes((OK,)))

    def _serve(self):
        try:
            while True:
                cmd = self._read(1)[0]
                self.commands.append(cmd)
                if cmd == 0x30:  # GET_SYNC
                    self._reply()
                elif cmd == 0x41:  # GET_PARAMETER
                    p = self._read(1)[0]
                    self._reply(bytes(({0x81: 8, 0x82: 3}.get(p, 3),)))  # Optiboot 8.3
                elif cmd == 0x42:  # SET_DEVICE: 20 parameter bytes
                    self._read(20)
                    self._reply()
                elif cmd == 0x45:  # SET_DEVICE_EXT: a length byte, then length - 1 parameters
                    n = self._read(1)[0]
                    self._read(max(0, n - 1))
                    self._reply()
                elif cmd in (0x50, 0x51):  # ENTER / LEAVE_PROGMODE
                    self._reply()
                elif cmd == 0x75:  # READ_SIGN
                    self._reply(SIGNATURE)
                elif cmd == 0x55:  # LOAD_ADDRESS (word address)
                    lo, hi = self._read(2)
                    self.address = (lo | hi << 8) * 2
                    self._reply()
                elif cmd == 0x56:  # UNIVERSAL: the ISP instruction; Read Signature Byte (0x30 0x00 addr) as the
                    isp = self._read(4)  # chip answers it (what -c stk500v1 asks), anything else (fuses, erase) 0
                    self._reply(bytes((SIGNATURE[isp[2] & 3] if isp[0] == 0x30 and isp[2] < 3 else 0,)))
                elif cmd == 0x64:  # PROG_PAGE
                    hi, lo, mem = self._read(3)
                    data = self._read(hi << 8 | lo)
                    if mem == ord("F"):
                        self.flash[self.address : self.address + len(data)] = data
                    self._reply()
                elif cmd == 0x74:  # READ_PAGE
                    hi, lo, mem = self._read(3)
                    n = hi << 8 | lo
                    data = bytes(self.flash[self.address : self.address + n]) if mem == ord("F") else b"\xff" * n
                    self._reply(data)
                else:  # anything else: skip to the end of the command
                    while self._read(1)[0] != EOP:
                        pass
                    os.write(self.master, bytes((INSYNC, OK)))
        except EOFError:
            return


def read_ihex(path) -> dict[int, int]:
    """The bytes of an Intel hex file: address -> value."""
    mem, base = {}, 0
    for line in open(path):
        line = line.strip()
        if not line.startswith(":"):
            continue
        raw = bytes.fromhex(line[1:])
        n, addr, kind, data = raw[0], raw[1] << 8 | raw[2], raw[3], raw[4 : 4 + raw[0]]
        assert len(raw) == n + 5 and sum(raw) & 0xFF == 0, f"bad record length or checksum in {line}"
        if kind == 0:
            for i, b in enumerate(data):
                mem[base + addr + i] = b
        elif kind == 2:
            base = (data[0] << 8 | data[1]) << 4
        elif kind == 4:
            base = (data[0] << 8 | data[1]) << 16
    return mem
