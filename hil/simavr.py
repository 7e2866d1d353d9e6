"""The AVR binary in simavr: processor in the loop, lockstep in emulated time.

The ATmega328P firmware built by avr-gcc (the image that is flashed) runs in our
harness on libsimavr (``firmware/sim/twsbr_sim.c``), loaded in-process through
ctypes.  The link feeds the emulated USART0 and collects what the firmware
transmits; after each exchange the emulation runs on to the end of the period,
so emulated time is plant time: the firmware's Timer1 ticks, watchdog and
ISR timing are those of the chip at 16 MHz.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from twsbr.codegen.build import AVR_F_CPU, avr_firmware, sim_tools
from twsbr.errors import TwsbrError

from .transport import FramedLink, LinkError

CPU_DONE, CPU_CRASHED = 7, 8  # simavr's cpu_Done, cpu_Crashed


class SimavrError(TwsbrError):
    """The emulator could not load or run the firmware."""


def _load(lib_path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(lib_path))
    lib.twsbr_sim_open.restype = ctypes.c_void_p
    lib.twsbr_sim_open.argtypes = [ctypes.c_char_p, ctypes.c_uint32]
    lib.twsbr_sim_feed.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int]
    lib.twsbr_sim_run.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_int, ctypes.c_uint64]
    lib.twsbr_sim_cycle.restype = ctypes.c_uint64
    lib.twsbr_sim_cycle.argtypes = [ctypes.c_void_p]
    lib.twsbr_sim_state.argtypes = [ctypes.c_void_p]
    lib.twsbr_sim_close.argtypes = [ctypes.c_void_p]
    return lib


class SimLink(FramedLink):
    """Framed serial into the emulated USART0 (1 Mbaud, as the firmware sets it)."""

    def __init__(self, lib: ctypes.CDLL, handle: int, T: float, freq: int = AVR_F_CPU):
        super().__init__()
        self.lib, self.h = lib, handle
        self.freq = freq
        self.period = int(round(T * freq))
        self._buf = ctypes.create_string_buffer(4096)
        self.url = "simavr://atmega328p"

    def cycle(self) -> int:
        return int(self.lib.twsbr_sim_cycle(self.h))

    def write_raw(self, data: bytes) -> None:
        done = 0
        while done < len(data):
            n = self.lib.twsbr_sim_feed(self.h, data[done:], len(data) - done)
            done += n
            if done < len(data):  # the queue is full: let the firmware read some
                self._run(1, self.cycle() + 20_000)

    def _run(self, want: int, until: int) -> None:
        n = self.lib.twsbr_sim_run(self.h, self._buf, len(self._buf), want, until)
        if n < 0:
            raise LinkError(f"the emulated AVR stopped (simavr state {self.lib.twsbr_sim_state(self.h)})")
        if n:
            self._pending += self.parser.feed(self._buf.raw[:n])

    def receive(self, count, timeout):
        """Run the emulation until ``count`` frames came out or ``timeout`` seconds of emulated time passed."""
        until = self.cycle() + int(timeout * self.freq)
        while len(self._pending) < count and self.cycle() < until:
            self._run(1, until)
        return self._take(count)

    def end_period(self, k: int, t0_cycle: int) -> None:
        """Lockstep in emulated time: run on to the end of period k."""
        self._run(1 << 30, t0_cycle + (k + 1) * self.period)

    def close(self):
        pass


class SimavrTarget:
    """The ATmega328P firmware in simavr, bridged in-process (deterministic lockstep)."""

    name = "simavr"

    def __init__(self, gen_dir: Path, T: float, transport: str = "serial", bridge: str = "inprocess",
                 use_float: bool = False, image=None):
        if transport != "serial":
            raise SimavrError("the simavr target speaks the serial framing (the MCP2515 CAN HAL has no model in simavr)")
        if bridge != "inprocess":
            raise SimavrError(f"bridge {bridge!r}: only 'inprocess' (ctypes, lockstep in emulated time) is provided")
        self.image = image if image is not None else avr_firmware(gen_dir, "serial", use_float=use_float)
        lib_path, _ = sim_tools()
        self.lib = _load(lib_path)
        self.T = T
        self.handle = None

    def start(self) -> SimLink:
        self.handle = self.lib.twsbr_sim_open(str(self.image.elf).encode(), AVR_F_CPU)
        if not self.handle:
            raise SimavrError(f"simavr could not load {self.image.elf}")
        link = SimLink(self.lib, self.handle, self.T)
        link._run(1, 20_000)  # let the firmware boot (hal_init) before the first byte
        return link

    def stop(self) -> None:
        if self.handle:
            self.lib.twsbr_sim_close(self.handle)
            self.handle = None
