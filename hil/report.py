"""Output files of a run: trajectory.csv, telemetry.csv, metrics.json and the paper's panels as PNG."""

from __future__ import annotations

import io
import json
import pickle
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from twsbr.errors import TwsbrError
from twsbr.fsutil import write_atomic
from twsbr.qformat import STATE

TRAJECTORY_COLUMNS = ("t",) + STATE + ("v_l", "v_r")


def trajectory_csv(run) -> str:
    """Columns t,theta,psi,dtheta,dpsi,phi,dphi,v_l,v_r in SI units; v over [t_k, t_k+1) (last row repeats)."""
    n = len(run.t)
    v = np.vstack([run.v, run.v[-1:]]) if len(run.v) else np.zeros((n, 2))
    data = np.column_stack([run.t, run.x, v[:n]])
    buf = io.StringIO()
    buf.write(",".join(TRAJECTORY_COLUMNS) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    return buf.getvalue()


def telemetry_csv(run) -> str:
    """Per period: the firmware's duties, sliding variable, step cycles, faults, the reference."""
    buf = io.StringIO()
    buf.write("t,duty_l,duty_r,s,cycles,isr_cycles,faults,phi_r,dphi_r,ddphi_r\n")
    n = len(run.v)
    data = np.column_stack([run.t[:n], run.duty, run.s, run.cycles, run.isr_cycles, run.faults, run.ref[:n]])
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    return buf.getvalue()


# the paper's balance panels (Figs. 4-9): title, run -> (t, y)
BALANCE_PANELS = [
    ("(a) average wheel angle theta [rad]", lambda r: (r.t, r.x[:, 0])),
    ("(b) average wheel rate dtheta [rad/s]", lambda r: (r.t, r.x[:, 2])),
    ("(c) body pitch psi [rad]", lambda r: (r.t, r.x[:, 1])),
    ("(d) pitch rate dpsi [rad/s]", lambda r: (r.t, r.x[:, 3])),
    ("(e) control input u1 = v_l + v_r [V]", lambda r: (r.t[:-1], r.v[:, 0] + r.v[:, 1])),
    ("(f) sliding surface s [V s]", lambda r: (r.t[:-1], r.s)),
]


def _figure(figsize, rows: int, cols: int):
    """A bare matplotlib Figure: no pyplot, no global state (a run's PNG is on the command's path)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(rows, cols, squeeze=False)


def _figure_balance(runs: dict, title: str):
    fig, ax = _figure((11, 9), 3, 2)
    for a, (label, get) in zip(ax.ravel(), BALANCE_PANELS):
        for name, r in runs.items():
            tt, yy = get(r)
            a.plot(tt, yy, label=name, lw=1)
        a.set_title(label, fontsize=9)
        a.set_xlabel("t [s]", fontsize=8)
        a.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.06, top=0.92, hspace=0.45, wspace=0.2)
    return fig


def _figure_steering(runs: dict, title: str):
    fig, ax = _figure((11, 4), 1, 2)
    ax = ax[0]
    first = next(iter(runs.values()))
    ax[0].plot(first.t, first.ref[:, 0], "k--", label="phi_r = sin t", lw=1)
    ax[1].plot(first.t, first.ref[:, 1], "k--", label="dphi_r = cos t", lw=1)
    for name, r in runs.items():
        ax[0].plot(r.t, r.x[:, 4], label=name, lw=1)
        ax[1].plot(r.t, r.x[:, 5], label=name, lw=1)
    ax[0].set_title("(a) yaw phi [rad]", fontsize=9)
    ax[1].set_title("(b) yaw rate dphi [rad/s]", fontsize=9)
    for a in ax:
        a.grid(alpha=0.3)
        a.set_xlabel("t [s]", fontsize=8)
        a.legend(fontsize=7)
    fig.suptitle(title)
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.13, top=0.85, wspace=0.2)
    return fig


def png_bytes(fig) -> bytes:
    """The figure as PNG bytes, without a timestamp or version (byte-reproducible)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, metadata={"Software": None})
    if getattr(fig.canvas, "manager", None) is not None:  # made with pyplot: let it go
        import matplotlib.pyplot as plt

        plt.close(fig)
    return buf.getvalue()


def plot_runs(runs: dict, title: str, steering: bool) -> bytes:
    """The paper's panel layout (Figs. 3-9: six balance panels; Figs. 10-13: yaw tracking) as PNG bytes."""
    return png_bytes(_figure_steering(runs, title) if steering else _figure_balance(runs, title))


class PlotWorker:
    """A child process that imports matplotlib while the run goes on, then draws the run's
    PNGs: the import takes about as long as a whole run, so a command that plots ends that
    much sooner.  The bytes are those :func:`plot_runs` makes in-process."""

    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", "from twsbr.hil.report import _serve_plots; _serve_plots()"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    def draw(self, jobs: list[tuple]) -> list[bytes]:
        """:func:`plot_runs` of each ``(runs, title, steering)``.

        Raises
        ------
        TwsbrError
            If the worker failed, with what it said.
        """
        out, err = self.proc.communicate(pickle.dumps(jobs))
        if self.proc.returncode != 0:
            raise TwsbrError(f"the plot worker failed (exit {self.proc.returncode}): {err.decode(errors='replace')[-800:]}")
        return pickle.loads(out)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@contextmanager
def plot_worker(wanted: bool):
    """A :class:`PlotWorker` when ``wanted`` (else None), stopped on the way out."""
    worker = PlotWorker() if wanted else None
    try:
        yield worker
    finally:
        if worker is not None:
            worker.close()


def _serve_plots() -> None:
    import matplotlib.figure  # noqa: F401  the slow part, before the run's data arrives

    jobs = pickle.load(sys.stdin.buffer)
    sys.stdout.buffer.write(pickle.dumps([plot_runs(*job) for job in jobs]))


def write_run(out_dir: Path, run, metrics: dict, extra: dict | None = None, plot: bool | PlotWorker = True) -> list[Path]:
    """trajectory.csv, telemetry.csv, metrics.json and, with ``plot``, balance.png (and steering.png
    for a tracking run); ``plot`` may be a :class:`PlotWorker` to draw them."""
    out_dir = Path(out_dir)
    label = f"{run.balance} ({run.target}, {run.transport})"
    paths = [
        write_atomic(out_dir / "trajectory.csv", trajectory_csv(run)),
        write_atomic(out_dir / "telemetry.csv", telemetry_csv(run)),
        write_atomic(out_dir / "metrics.json", json.dumps({**metrics, **(extra or {})}, indent=2, sort_keys=True) + "\n"),
    ]
    if not plot:
        return paths
    runs = {label: SimpleNamespace(t=run.t, x=run.x, v=run.v, s=run.s, ref=run.ref)}  # what the panels draw
    jobs = [("balance.png", (runs, f"{run.scenario}: {run.balance}", False))]
    if np.any(run.ref[:, 0] != 0):
        jobs.append(("steering.png", (runs, f"{run.scenario}: {run.steering}", True)))
    pngs = plot.draw([job for _, job in jobs]) if isinstance(plot, PlotWorker) else [plot_runs(*job) for _, job in jobs]
    return paths + [write_atomic(out_dir / name, png) for (name, _), png in zip(jobs, pngs)]
