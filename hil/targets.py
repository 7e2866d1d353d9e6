"""Where the firmware runs: a host process (this module), simavr, a real board.

A target builds or locates the firmware for a rendered controller, starts it
and hands back a :class:`hil.transport.Link` to it.
"""

from __future__ import annotations

import select
import socket
import subprocess
import time
from pathlib import Path

from twsbr.codegen.build import host_firmware
from twsbr.errors import TwsbrError

from .transport import CanLink, Link, LinkError, SerialLink

TRANSPORTS = ("serial", "can")


class TargetError(TwsbrError):
    """The firmware could not be built or started."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class HostTarget:
    """The host-built firmware (hal/host) as a child process.

    ``transport``: "serial" (framed bytes) or "can" (slcan line protocol);
    ``endpoint``: "pty" (a pseudo-terminal the firmware creates) or "tcp"
    (pyserial's socket:// to the firmware's TCP port).
    """

    name = "host"

    def __init__(self, gen_dir: Path, transport: str = "serial", endpoint: str = "pty", sanitize: bool = False,
                 exe: Path | None = None):
        if transport not in TRANSPORTS:
            raise TargetError(f"transport {transport!r}: expected one of {', '.join(TRANSPORTS)}")
        if endpoint not in ("pty", "tcp"):
            raise TargetError(f"endpoint {endpoint!r}: expected 'pty' or 'tcp'")
        self.exe = exe if exe is not None else host_firmware(gen_dir, sanitize=sanitize)
        self.transport, self.endpoint = transport, endpoint
        self.proc: subprocess.Popen | None = None

    def start(self) -> Link:
        args = [str(self.exe)]
        if self.endpoint == "pty":
            args.append("--pty")
        else:
            args += ["--tcp", str(_free_port())]
        if self.transport == "can":
            args.append("--slcan")
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ready, _, _ = select.select([self.proc.stdout], [], [], 10.0)
        line = self.proc.stdout.readline() if ready else ""
        if not line:
            self.stop()
            raise TargetError(f"the host firmware did not start: {self.proc.stderr.read() if self.proc else ''}")
        kind, where = line.split()
        url = where if kind == "PTY" else f"socket://127.0.0.1:{where}"
        deadline = time.monotonic() + 5
        while True:
            try:
                return CanLink(url) if self.transport == "can" else SerialLink(url)
            except LinkError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.01)

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            for f in (self.proc.stdout, self.proc.stderr):
                if f:
                    f.close()
            self.proc = None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None
