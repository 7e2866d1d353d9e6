"""The ``twsbr`` command line: parse arguments, call the library (:mod:`twsbr.api` and
the stages it names), print.  Imports are deferred to each command, so that a command
loads only what it uses."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import __version__, resources
from .errors import TwsbrError

DEFAULT_GAINS = Path("build/gains.json")


def _robot_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", type=Path, default=None, help="robot file (default: paper.toml, the paper's robot)")


def _print_synthesis(syn, out=None) -> None:
    from .codegen.pipeline import STEERING_CONTROLLERS

    out = out or sys.stdout
    r = syn.robot
    print(f"robot {r.name} ({r.source}), T = {r.T:g} s, design model: {syn.model.source}", file=out)
    head = f"{'controller':14s} {'family':9s} {'design':10s} {'rho@T':>9s}  {'stable_at_T':11s} check"
    print(head, file=out)
    print("-" * len(head), file=out)
    for name, d in syn.designs.items():
        c = syn.checks[name]
        kind = "discrete" if d.discrete else "continuous"
        note = ""
        if c.sim is not None and not c.sim.diverged:
            if name in STEERING_CONTROLLERS:
                note = f"tracking error {c.sim.tracking_error:.2e} rad, peak {c.sim.peak_command:.2f} V"
            elif c.sim.settle_time is not None:
                note = f"|psi| < {r.verify['psi_tol']:g} from {c.sim.settle_time:.2f} s, band |s| {c.sim.band_s:.1e}, peak {c.sim.peak_command:.2f} V"
        if c.reasons:
            note = "; ".join(c.reasons)
        print(f"{name:14s} {d.family:9s} {kind:10s} {c.spectral_radius:9.4f}  {'yes' if c.stable_at_T else 'NO':11s} {note}", file=out)
    for name, why in syn.failed.items():
        print(f"{name:14s} {'':9s} {'':10s} {'':>9s}  {'NO':11s} design failed: {why}", file=out)
    bad = [n for n, c in syn.checks.items() if not c.stable_at_T] + list(syn.failed)
    if bad:
        print(f"not emittable at T without --force: {', '.join(bad)}", file=out)


def cmd_synth(args) -> int:
    from . import api
    from .codegen.pipeline import require_stable

    t0 = time.perf_counter()
    syn = api.synthesize(api.load_robot(args.robot), args.controller or None, args.printed_model)
    if args.controller:
        require_stable(syn, args.controller, force=args.force)
    path, sha = api.write_gains(api.gains_of(syn), args.output)
    _print_synthesis(syn)
    print(f"wrote {path} (sha256 {sha[:16]}...) in {time.perf_counter() - t0:.2f} s")
    return 0


def cmd_audit(args) -> int:
    from . import api
    from .codegen.audit import audit, format_audit
    from .fsutil import write_atomic

    rows = audit(api.load_robot(args.robot))
    print(format_audit(rows))
    if args.json:
        write_atomic(args.json, api.audit_json(rows))
        print(f"wrote {args.json}")
    return 0


def cmd_render(args) -> int:
    from . import api
    from .fsutil import write_atomic

    gains = api.load_gains(args.gains)
    pair = gains.pair(args.controller, args.steering, force=args.force)
    sources = api.render(gains, api.fixed_point(gains, pair), args.output)
    paths = list(sources.paths)
    if args.copy_gains:
        paths.append(write_atomic(Path(args.output) / "gains.json", Path(args.gains).read_bytes()))
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_diff(args) -> int:
    from .codegen.diff import diff, read_source

    old, old_name = read_source(args.old)
    new, new_name = read_source(args.new)
    print(f"--- {old_name}\n+++ {new_name}")
    print("\n".join(diff(old, new)))
    return 0


def cmd_build(args) -> int:
    import json

    from .codegen import build
    from .fsutil import write_atomic

    out = Path(args.output)
    report = {}
    for target in args.target.split(","):
        if target == "host":
            path = build.build_host_firmware(args.gen, out)
            print(f"host       {path}")
        elif target == "avr":
            img = build.build_avr_firmware(args.gen, out, "serial")
            report["avr"] = {"flash": img.flash, "ram": img.ram, "elf": img.elf.name, "hex": img.hex.name}
            print(f"avr        {img.hex}  flash {img.flash} B of 32768, RAM {img.ram} B of 2048 (static)")
        elif target == "avr-can":
            img = build.build_avr_firmware(args.gen, out, "can")
            report["avr-can"] = {"flash": img.flash, "ram": img.ram, "elf": img.elf.name, "hex": img.hex.name}
            print(f"avr-can    {img.hex}  flash {img.flash} B, RAM {img.ram} B (static)")
        elif target == "arm":
            img = build.build_arm_firmware(args.gen, out)
            report["cortex-m3"] = {"flash": img.flash, "ram": img.ram, "elf": img.elf.name}
            print(f"cortex-m3  {img.elf}  flash {img.flash} B, RAM {img.ram} B (static)")
        elif target == "sim":
            lib, exe = build.build_sim_tools(out)
            print(f"simavr     {lib} {exe}")
        else:
            raise TwsbrError(f"unknown target {target!r}; expected host, avr, avr-can, arm or sim")
    if report:
        write_atomic(out / "size.json", json.dumps(report, indent=2, sort_keys=True) + "\n")
    return 0


def cmd_check_generated(args) -> int:
    from .codegen.generated import check_generated

    problems = check_generated(args.robot, Path(args.gen))
    if problems:
        print("firmware/generated is stale:\n  " + "\n  ".join(problems), file=sys.stderr)
        print("regenerate with `make firmware` and commit the result", file=sys.stderr)
        return 1
    print(f"{args.gen} is up to date with {args.robot or resources.robot('paper')}")
    return 0


def _print_session(ses, sc, args) -> None:
    m = ses.metrics
    print(f"{sc.name}: {m['controller']} on {m['target']} over {m['transport']} ({m['timing']}, {sc.mode} mode)")
    print(f"  IATE {m['IATE']:.4g}  IAPE {m['IAPE']:.4g}  IASA {m['IASA']:.4g}  CWPEI {m['CWPEI_percent']:.2f} %")
    settle = m["settling_time_psi"]
    print(f"  |psi| < {m['psi_tol']:g} rad from {settle:.2f} s" if settle is not None else "  |psi| never settled")
    print(f"  peak {m['peak_voltage']:.2f} V, chattering (total variation v_l) {m['chattering']['total_variation_v_l']:.1f} V")
    if "versus_python_double" in m:
        print(f"  max |psi_hil - psi_python| = {m['versus_python_double']['max_abs_psi_diff']:.2e} rad")
    if "realtime" in m:
        rt = m["realtime"]
        print(f"  deadline misses {rt['deadline_misses']}, latency median {rt['latency_ms']['median']} ms, max {rt['latency_ms']['max']} ms")
    print(f"  {m['realtime_factor']:.0f}x real time; wrote {', '.join(p.name for p in ses.paths)} in {args.output}")


def cmd_hil(args) -> int:
    from . import api

    gains = api.load_gains(args.gains)
    sc = api.load_scenario(args.scenario)
    pair = gains.pair(args.controller, args.steering, force=args.force)
    ses = api.hil(gains, sc, pair, args.output, target=args.target, transport=args.transport, realtime=args.realtime,
                  plot=not args.no_plot, endpoint=args.endpoint, port=args.port)
    _print_session(ses, sc, args)
    return 0


def cmd_pil(args) -> int:
    args.target = "simavr"
    args.transport = "serial"
    args.realtime = False
    args.endpoint = "pty"
    args.port = None
    return cmd_hil(args)


def cmd_target_report(args) -> int:
    from . import api
    from .hil.target_report import format_report, measure, write_report

    gains = api.load_gains(args.gains)
    pair = gains.pair(args.controller, args.steering, force=True)
    report = measure(gains, api.load_scenario(args.scenario), pair, Path(args.work))
    print(format_report(report))
    path = write_report(report, Path(args.output))
    print(f"wrote {path}")
    return 0


def cmd_flash(args) -> int:
    from .hil.board import flash

    out = flash(Path(args.hex), args.port)
    print(out.strip().splitlines()[-3] if out.strip() else "flashed")
    print(f"flashed {args.hex} through {args.port}")
    return 0


def cmd_reproduce(args) -> int:
    from . import api
    from .hil.experiments import reproduction_plan, run_batch
    from .hil.metrics import check_rule
    from .hil.reproduction import write_report

    robot = api.load_robot(args.robot)
    t0 = time.perf_counter()
    rule = check_rule(args.cwpei_rule)
    gains, groups = reproduction_plan(robot, args.target, args.controllers.split(",") if args.controllers else None,
                                      args.duration, switching=not args.no_switching, fidelity=not args.no_fidelity)
    results = run_batch(groups, args.workers)
    seconds = time.perf_counter() - t0
    path = write_report(robot, gains, results, Path(args.output), args.target, seconds, rule)
    voided = [f"{r.label}/{r.scenario}: {r.error}" for r in results if r.error]
    print(f"{len(results)} runs on {args.target} in {seconds:.1f} s; wrote {path}")
    for v in voided:
        print(f"  void run {v}")
    return 0


def cmd_sweep(args) -> int:
    import dataclasses
    import tomllib

    from . import api
    from .hil.sweep import check_ranges, sweep
    from .hil.sweep_report import summarise, write_sweep

    gains = api.load_gains(args.gains)
    try:
        raw = tomllib.loads(Path(args.ranges).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise TwsbrError(f"cannot read ranges file {args.ranges}: {exc}") from None
    ranges = check_ranges(raw.get("ranges"), str(args.ranges))
    sc = api.load_scenario(args.scenario)
    if args.duration:
        sc = dataclasses.replace(sc, duration=args.duration)
    pair = gains.pair(args.controller, args.steering, force=args.force)
    balance, steering = pair.names
    samples, names, _, seconds = sweep(gains, balance, steering, ranges, args.n, args.seed, sc, args.target, args.workers,
                                       args.batch, args.dask)
    summary = summarise(samples, seconds, balance, args.target, args.seed)
    paths = write_sweep(Path(args.output), summary, samples, names, plot=not args.no_plot)
    o, c = summary["outcomes"], summary["cwpei_percent"]
    share = summary["balanced_share"]
    print(f"{balance}: {summary['runs']} runs on {args.target}: {o['balanced']} balanced, {o['not settled']} not settled, "
          f"{o['fell']} fell, {o['cut off']} cut off, {o['void']} void"
          + (f" ({100 * share:.1f} % of the completed runs balanced)" if share is not None else ""))
    if c["median"] is not None:
        print(f"  CWPEI median {c['median']:.2f} %, 5-95 % [{c['p5']:.2f}, {c['p95']:.2f}] %, worst {c['max']:.2f} % "
              f"(run {summary['worst_case']['run']})")
    print(f"  {seconds:.1f} s: {summary['runs_per_second']:.1f} runs/s; wrote {', '.join(p.name for p in paths)} in {args.output}")
    if args.min_balanced is not None and (share is None or share < args.min_balanced):
        print(f"twsbr sweep: {0 if share is None else 100 * share:.1f} % balanced, below --min-balanced "
              f"{100 * args.min_balanced:.1f} %", file=sys.stderr)
        return 1
    return 0


def cmd_run(args) -> int:
    """The main job on one robot (:func:`twsbr.api.main_job`)."""
    from . import api
    from .codegen.audit import format_audit

    job = api.main_job(args.robot, args.build)
    out = Path(args.build)
    print("== synth")
    _print_synthesis(job.synthesis)
    print(f"wrote {job.gains_path} (sha256 {job.gains.sha256[:16]}...)")
    print("\n== audit")
    print(format_audit(job.audit))
    print(f"wrote {out / 'audit.json'}")
    bal, st = job.pair.names
    print(f"\n== render {bal} + {st or 'no steering'} -> {job.sources.dir}")
    print("== build")
    print(f"host {job.host}\navr  {job.avr.hex}: flash {job.avr.flash} B, RAM {job.avr.ram} B\n"
          f"cortex-m3 {job.arm.elf}: flash {job.arm.flash} B, RAM {job.arm.ram} B")
    print("\n== HIL: exp1.toml on the host build over a pty")
    m = job.session.metrics
    settle = m["settling_time_psi"]
    print(f"IATE {m['IATE']:.4g}  IAPE {m['IAPE']:.4g}  IASA {m['IASA']:.4g}  CWPEI {m['CWPEI_percent']:.2f} %")
    print(f"|psi| < {m['psi_tol']:g} rad from {settle:.2f} s" if settle is not None else "|psi| never settled")
    print(f"peak {m['peak_voltage']:.2f} V; max |psi_hil - psi_python| = {m['versus_python_double']['max_abs_psi_diff']:.2e} rad")
    print(f"wrote {', '.join(str(p) for p in job.session.paths)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="twsbr", description="LMI-SMC TWSBR controller synthesis, C generation and HIL")
    parser.add_argument("--version", action="version", version=f"twsbr {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("synth", help="design and check every controller; write gains.json")
    _robot_arg(p)
    p.add_argument("-o", "--output", type=Path, default=DEFAULT_GAINS, help="gains file (default build/gains.json)")
    p.add_argument("--controller", action="append", help="design only this controller (repeatable); refuses one that fails at T")
    p.add_argument("--printed-model", action="store_true", help="design on the paper's printed Eq. 38/39 matrices")
    p.add_argument("--force", action="store_true", help="write a requested controller even if it fails at T")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("audit", help="the paper's printed numbers beside ours, with verdicts")
    _robot_arg(p)
    p.add_argument("--json", type=Path, help="also write the rows as JSON")
    p.set_defaults(func=cmd_audit)

    p = sub.add_parser("render", help="render fixed-point and float C for a controller pair from gains.json")
    p.add_argument("--gains", type=Path, default=DEFAULT_GAINS, help="gains file (default build/gains.json)")
    p.add_argument("--controller", help="balance controller (default: the robot file's [firmware] balance)")
    p.add_argument("--steering", help="steering controller, or 'none' (default: [firmware] steering)")
    p.add_argument("-o", "--output", type=Path, default=Path("firmware/generated"), help="output directory")
    p.add_argument("--copy-gains", action="store_true", help="also copy gains.json next to the sources (the committed input record)")
    p.add_argument("--force", action="store_true", help="render controllers that fail at T")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("diff", help="changed gains between two gains.json files or git revisions, with the closed-loop effect")
    p.add_argument("old", help="gains.json path, or a git revision (REV or REV:path; default path firmware/generated/gains.json)")
    p.add_argument("new", help="as OLD")
    p.set_defaults(func=cmd_diff)

    p = sub.add_parser("build", help="compile the generated C for host, AVR and Cortex-M3; size report")
    p.add_argument("--gen", type=Path, default=Path("firmware/generated"), help="generated sources (default firmware/generated)")
    p.add_argument("-o", "--output", type=Path, default=Path("build/fw"), help="output directory (default build/fw)")
    p.add_argument("--target", default="host,avr,arm", help="comma list of host, avr, avr-can, arm, sim (default host,avr,arm)")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("check-generated", help="fail if firmware/generated is stale against the robot file and templates")
    _robot_arg(p)
    p.add_argument("--gen", type=Path, default=Path("firmware/generated"))
    p.set_defaults(func=cmd_check_generated)

    p = sub.add_parser("hil", help="run a scenario through the firmware on a target against the nonlinear plant")
    p.add_argument("--scenario", type=Path, required=True, help="scenario TOML (scenarios/)")
    p.add_argument("--gains", type=Path, default=DEFAULT_GAINS)
    p.add_argument("--controller", help="balance controller (default: gains' [firmware] balance)")
    p.add_argument("--steering", help="steering controller or 'none' (default: [firmware] steering)")
    p.add_argument("--target", default="host", choices=("host", "sil", "simavr", "board"),
                   help="host build over a pty or TCP (default), sil (in-process library), simavr (the AVR binary), board")
    p.add_argument("--transport", default="serial", choices=("serial", "can"))
    p.add_argument("--endpoint", default="pty", choices=("pty", "tcp"), help="host target: pty or socket:// (default pty)")
    p.add_argument("--port", help="board target: serial port, e.g. /dev/ttyACM0")
    p.add_argument("--realtime", action="store_true", help="real-time mode instead of lockstep")
    p.add_argument("--force", action="store_true", help="run controllers that fail at T")
    p.add_argument("--no-plot", action="store_true", help="write no PNG")
    p.add_argument("-o", "--output", type=Path, default=Path("build/hil"), help="output directory")
    p.set_defaults(func=cmd_hil)

    p = sub.add_parser("pil", help="processor in the loop: hil --target simavr (the AVR binary in simavr)")
    p.add_argument("--scenario", type=Path, required=True)
    p.add_argument("--gains", type=Path, default=DEFAULT_GAINS)
    p.add_argument("--controller")
    p.add_argument("--steering")
    p.add_argument("--force", action="store_true")
    p.add_argument("--no-plot", action="store_true", help="write no PNG")
    p.add_argument("-o", "--output", type=Path, default=Path("build/pil"))
    p.set_defaults(func=cmd_pil)

    p = sub.add_parser("target-report", help="cycles per step and ISR, share of the period, flash and RAM (fixed vs float, simavr)")
    p.add_argument("--gains", type=Path, default=Path("firmware/generated/gains.json"))
    p.add_argument("--scenario", type=Path, default=resources.scenario("exp1"))
    p.add_argument("--controller")
    p.add_argument("--steering")
    p.add_argument("--work", type=Path, default=Path("build/target-report"))
    p.add_argument("-o", "--output", type=Path, default=Path("build/target-report.json"))
    p.set_defaults(func=cmd_target_report)

    p = sub.add_parser("flash", help="flash the AVR .hex to a board with avrdude (-c arduino -p m328p)")
    p.add_argument("--hex", type=Path, default=Path("build/fw/twsbr_fw_avr.hex"))
    p.add_argument("--port", default=None, help="serial port (default /dev/ttyACM0)")
    p.set_defaults(func=cmd_flash)

    p = sub.add_parser("reproduce", help="the paper's results section through the firmware: Table 3, Per, figures, errata")
    _robot_arg(p)
    p.add_argument("-o", "--output", type=Path, default=Path("docs/reproduction"), help="report directory (default docs/reproduction)")
    p.add_argument("--target", default="host", choices=("host", "simavr"), help="host firmware (default) or the AVR binary in simavr")
    p.add_argument("--controllers", help="comma list of balance controllers (default: all of Table 3 and the discrete variants)")
    p.add_argument("--duration", type=float, help="shorten every run to this many seconds (default: the scenarios' 10 s)")
    p.add_argument("--no-switching", action="store_true", help="skip the switching-function runs of Fig. 3")
    p.add_argument("--no-fidelity", action="store_true",
                   help="skip the runs behind the gap analysis (paper's P scale, printed gains, Eq. 39 steering, section 5)")
    p.add_argument("--cwpei-rule", default="per-run",
                   help="normalisers of Eq. 70 for the headline Table 3 and Per: per-run (default) or fixed; the report shows both")
    p.add_argument("--workers", type=int, help="parallel runs (default: one per free core pair for host, per core for simavr)")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("sweep", help="Monte Carlo over parameter uncertainty, batched through the generated C")
    p.add_argument("--gains", type=Path, default=DEFAULT_GAINS, help="gains file (default build/gains.json)")
    p.add_argument("--controller", help="balance controller (default: gains' [firmware] balance)")
    p.add_argument("--steering", help="steering controller or 'none' (default: gains' [firmware] steering)")
    p.add_argument("--force", action="store_true", help="sweep a controller that fails at T")
    p.add_argument("--ranges", type=Path, default=resources.robot("paper_uncertainty"),
                   help="TOML of relative ranges per plant parameter (default robots/paper_uncertainty.toml)")
    p.add_argument("-n", type=int, default=100, help="number of runs (default 100)")
    p.add_argument("--seed", type=int, default=1, help="seed of the parameter draws (default 1)")
    p.add_argument("--scenario", type=Path, default=resources.scenario("exp1"),
                   help="scenario each run plays (default scenarios/exp1.toml)")
    p.add_argument("--duration", type=float, help="run length override, s")
    p.add_argument("--target", default="sil", choices=("sil", "python", "host", "simavr"),
                   help="sil: the generated C in-process, batched (default); python: the double-precision law, batched; "
                        "host: the host build over a pty; simavr: the AVR binary")
    p.add_argument("--workers", type=int, help="worker processes (default: one per core)")
    p.add_argument("--batch", type=int, help="runs per batch (default: the runs shared out over the workers, at most 512)")
    p.add_argument("--dask", help="scheduler address of a Dask cluster (optional extra twsbr[dask])")
    p.add_argument("--min-balanced", type=float, help="exit 1 when the balanced share of the completed runs is below this fraction")
    p.add_argument("--no-plot", action="store_true", help="do not draw the CWPEI histogram")
    p.add_argument("-o", "--output", type=Path, default=Path("build/sweep"), help="output directory (default build/sweep)")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("run", help="the main job: synth, audit, render, build, host HIL of experiment 1, score, plots")
    _robot_arg(p)
    p.add_argument("--build", type=Path, default=Path("build"), help="output directory (default build/)")
    p.set_defaults(func=cmd_run)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except TwsbrError as exc:
        print(f"twsbr {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
