"""Stages ``context`` and ``render``: a fixed-point design -> C sources from templates/.

One jinja2 Environment with StrictUndefined; templates are named ``<out>.j2``
and do no arithmetic: every number arrives here pre-formatted.  Output files
carry a DO-NOT-EDIT header with the generator version and the SHA-256 of the
canonical inputs, no timestamps, and are written atomically.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import jinja2

from twsbr import __version__, resources
from twsbr.contract import Controller, Gains
from twsbr.fsutil import write_atomic
from twsbr.qformat import INPUTS

from .board import board_context
from .estimator import STATE_GUARD, QFilter
from .guard import guard_context
from .quantise import TANH_LUT_RANGE, TANH_LUT_SEGMENTS, FixedPoint, QDot, QLaw
Z_PARTS = ("phi", "phi_r", "dphi", "dphi_r")  # inputs of the steering errors: always clamped
TANH_T_FRAC = 12  # |s/Delta| enters the tanh table in Q12
CONTROLLER_OUTPUTS = ("twsbr_params.h", "twsbr_ctrl.h", "twsbr_ctrl_q.c", "twsbr_ctrl_f.c", "twsbr_est.h", "twsbr_est.c",
                      "twsbr_board.h")

UNITS = {
    "theta": "rad",
    "psi": "rad",
    "dtheta": "rad/s",
    "dpsi": "rad/s",
    "phi": "rad",
    "dphi": "rad/s",
    "phi_r": "rad",
    "dphi_r": "rad/s",
    "ddphi_r": "rad/s^2",
    "z0": "rad",
    "z1": "rad/s",
}


def environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(resources.templates())),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
        autoescape=False,
    )


def _f(v: float, digits: int = 6) -> str:
    """A real number for a comment."""
    return f"{v:.{digits}g}"


def _cfloat(v: float) -> str:
    """A C float literal that round-trips to the float32 nearest v."""
    s = f"{v:.9g}"
    if "e" not in s and "." not in s:
        s += ".0"
    return s + "f"


def _terms(prefix: str, dot: QDot, per_volt: float | None, u_name: str) -> list[dict]:
    """Template rows of a dot product; ``per_volt`` converts duty units back to volts of ``u_name``."""
    out = []
    for t in dot.terms:
        unit = UNITS[t.signal]
        if per_volt:
            comment = f"{_f(t.gain)} duty per {unit} = {_f(t.gain / per_volt)} V of {u_name} per {unit}"
        else:
            comment = f"{_f(t.gain)} per {unit}"
        out.append(
            {
                "name": f"{prefix}_{t.signal.upper()}",
                "q": str(t.q),
                "qfmt": f"Q{t.shift}",
                "var": t.signal,
                "comment": comment,
                "cfloat": _cfloat(t.gain),
            }
        )
    return out


def _law_context(tag: str, law: QLaw, fp: FixedPoint, entry: Controller) -> dict:
    scale = fp.duty_per_volt / 2.0
    ctx = {
        "tag": tag,
        "TAG": tag.upper(),
        "name": entry.name,
        "family": entry.family,
        "discrete": "discrete-time" if entry.discrete else "continuous-time",
        "switching": law.switching,
        "lin_terms": _terms(f"TWSBR_{tag.upper()}_K", law.lin, scale, "u1" if tag == "bal" else "u2"),
        "lin_bound": _f(law.lin.bound),
        "lin_error": _f(law.lin.error_bound, 3),
        "has_sigma": law.sigma is not None,
        "kappa_q": str(law.kappa_q),
        "kappa_qfmt": f"Q{law.acc_frac - law.sw_frac}",
        "acc_frac": str(law.acc_frac),
        "duty_shift": str(law.acc_frac - fp.duty_frac),
        "sw_frac": str(law.sw_frac),
        "sw_one": str(2**law.sw_frac),
        "sw_from_q15": str(15 - law.sw_frac),
        "kappa_real": _f(law.kappa),
        "kappa_volts": _f(law.kappa / scale),
        "kappa_cfloat": _cfloat(law.kappa),
        "Delta": _f(law.Delta),
    }
    used = [t.signal for t in law.lin.terms] + ([t.signal for t in law.sigma.terms] if law.sigma else [])
    z_parts = {"z0": ("phi", "phi_r"), "z1": ("dphi", "dphi_r")}
    ctx["z"] = [
        {"name": z, "NAME": z.upper(), "a": z_parts[z][0], "b": z_parts[z][1], "bound_cfloat": _cfloat(fp.signals[z].bound)}
        for z in ("z0", "z1")
        if z in used
    ]
    # z = phi - phi_r is an int16 difference of clamped inputs: the format holds twice the bound
    used += [p for z in ctx["z"] for p in (z["a"], z["b"])]
    ctx["inputs"] = [
        {
            "name": n,
            "NAME": n.upper(),
            "src": ("r->" if n.endswith("_r") else "x->") + n,
            "bound_cfloat": _cfloat(fp.signals[n].bound),
            "clamped": fp.signals[n].clamped or n in Z_PARTS,
        }
        for n in INPUTS
        if n in used
    ]
    if law.sigma is not None:
        ctx.update(
            {
                "sigma_terms": _terms(f"TWSBR_{tag.upper()}_C", law.sigma, None, "s/Delta"),
                "sigma_frac": str(law.sigma.acc_frac),
                "sigma_bound": _f(law.sigma.bound),
                "sigma_error": _f(law.sigma.error_bound, 3),
                "sigma_shift_out": str(law.sigma.acc_frac - fp.sigma_out_frac),
                "sw_shift": str(law.sigma.acc_frac - law.sw_frac),
                "delta_cfloat": _cfloat(law.Delta),
            }
        )
    return ctx


FILTER_UNITS = {"theta_minus_enc": "rad", "psi": "rad", "dtheta": "rad/s", "dpsi": "rad/s", "gyro_bias": "rad/s",
                "phi_minus_enc": "rad", "dphi": "rad/s"}


def _filter_context(f: QFilter, tag: str, var: str, v: str, name: str) -> dict:
    """A filter's tables: per row, its terms grouped by accumulator (a state term's low half
    two accumulators finer than its high half), as indices into the inputs ``v[]``:
    the states' high halves, their low halves, then the integer inputs."""
    n = len(f.states)
    src_index = {f"hi{j}": j for j in range(n)} | {f"lo{j}": n + j for j in range(n)}
    src_index |= {inp.name: 2 * n + k for k, inp in enumerate(f.inputs)}
    rows, offset = [], 0
    for i, row in enumerate(f.rows):
        groups: dict[int, list] = {g: [] for g in range(4)}
        for t in row.terms:
            groups[t.group].append((t.q, src_index[t.source]))
            if t.source.startswith("hi"):
                groups[t.group + 2].append((t.q, src_index["lo" + t.source[2:]]))
        terms = [t for g in range(4) for t in groups[g]]
        spans, at = [], offset
        for g in range(4):
            if groups[g]:
                spans.append({"shift": str(8 * g), "offset": str(at), "n": str(len(groups[g]))})
            at += len(groups[g])
        rows.append({
            "state": row.state, "index": str(i), "a": str(row.shift), "bound": str(row.acc_bound),
            "terms": [f"{{{2 * src}, {q}}}" for q, src in terms], "groups": spans,
            "op": "rshift" if row.shift > 0 else ("shl" if row.shift < 0 else "add"), "amount": str(abs(row.shift)),
        })
        offset += len(terms)
    states = [{"name": s, "q": str(h + STATE_GUARD), "bound": _f(b, 4), "unit": FILTER_UNITS[s]}
              for s, h, b in zip(f.states, f.hi_frac, f.state_bound)]
    z_max = [f"{math.ceil(b * 2.0 ** (h + STATE_GUARD))}L" for h, b in zip(f.hi_frac, f.state_bound)]
    sources = [f"hi({s})" for s in f.states] + [f"lo({s})" for s in f.states] + [inp.name for inp in f.inputs]
    return {"name": name, "tag": tag, "var": var, "v": v, "n": str(n), "rows": rows, "states": states, "z_max": z_max,
            "n_terms": str(offset), "n_sources": str(len(sources)),
            "sources_doc": ", ".join(sources), "states_doc": ", ".join(f"{s['name']} Q{s['q']}" for s in states)}


def _estimator_context(gains: Gains, fp: FixedPoint) -> dict:
    """The estimator's template context (codegen/estimator.py), every number formatted."""
    e = fp.estimator
    c = e.counters
    ctx = {
        "kalman": e.kind == "kalman",
        "kind_doc": ("steady-state Kalman filter designed from the model, with a gyro-bias state" if e.kind == "kalman"
                     else "complementary filter (the baseline), calibrated gyro bias"),
        "step_lim": str(c.step_lim), "dstep_lim": str(c.dstep_lim), "sum_lim": str(c.sum_lim), "dif_lim": str(c.dif_lim),
        "theta_m": str(c.theta.m), "theta_s": str(c.theta.s), "theta_frac": str(fp.signals["theta"].frac),
        "phi_m": str(c.phi.m), "phi_s": str(c.phi.s), "phi_frac": str(fp.signals["phi"].frac),
    }
    if e.kind == "kalman":
        ctx["macs"] = str(e.macs)
        ctx["bal"] = _filter_context(e.balance, "bal", "z", "v", "balance")
        ctx["st"] = _filter_context(e.steering, "st", "zs", "vs", "steering")
        outs = []
        for f, var in ((e.balance, "z"), (e.steering, "zs")):
            for o in f.outputs:
                plus = None
                if o.state == "theta":
                    plus = f"twsbr_scale(e->sum, (int16_t){c.theta.m}, {c.theta.s}u)"
                elif o.state == "phi":
                    plus = f"twsbr_scale(e->dif, (int16_t){c.phi.m}, {c.phi.s}u)"
                extra = (c.theta.error if o.state == "theta" else c.phi.error if o.state == "phi" else 0.0)
                outs.append({"name": o.state, "NAME": o.state.upper(), "var": var, "index": str(o.index), "shift": str(o.shift),
                             "plus": plus, "error": _f(o.error_lsb + extra, 3)})
        ctx["outputs"] = outs
        starts = []
        for i, sc in enumerate(e.balance.start):
            if sc is None:
                continue
            mean = "acc_mean" if e.balance.states[i] == "psi" else "gyro_mean"
            starts.append({"index": str(i), "mean": mean, "m": str(sc.m), "s": str(sc.s), "shift_right": sc.s >= 1,
                           "mul": str(2 ** max(0, -sc.s)) + "L", "doc": f"{e.balance.states[i]} from the calibration's {mean}"})
        ctx["starts"] = starts
    else:
        k = e.complementary
        ctx.update({
            "scales": [{"NAME": sc.name.upper(), "m": str(sc.m), "s": str(sc.s), "what": sc.what, "gain": _f(sc.gain)}
                       for sc in k["scales"]],
            "psi_hi_frac": str(k["psi_hi_frac"]), "psi_extra": str(k["psi_extra"]), "rate_b": str(k["rate_b"]),
            "cf_c": str(k["cf_c"]), "psi_hi_lim": str(k["psi_hi_lim"]), "psi_hi_bound": str(k["psi_hi_bound"]),
            "diff_bound": str(k["diff_bound"]), "rate_tau": _f(gains.sensors.rate_tau), "filter_tau": _f(gains.sensors.filter_tau),
        })
    return ctx


def regenerate_hint(gains: Gains) -> str:
    """The command that regenerates these files for this robot: for a bundled robot file
    (the same bytes), `make firmware` naming it; for another, synth on it and render."""
    bundled = resources.data_dir("robots") / gains.robot.file
    if bundled.is_file() and hashlib.sha256(bundled.read_bytes()).hexdigest() == gains.robot.sha256:
        return f"`make firmware ROBOT=robots/{gains.robot.file}`"
    return (f"`twsbr synth --robot PATH/{gains.robot.file} -o gains.json` then "
            f"`twsbr render --gains gains.json -o DIR`")


def selection_bytes(gains: Gains, balance: str, steering: str | None) -> bytes:
    """The canonical inputs of a render: gains.json bytes plus the controller selection."""
    sel = json.dumps({"balance": balance, "steering": steering, "gains_sha256": gains.sha256}, sort_keys=True)
    return gains.canonical_bytes() + sel.encode()


def build_context(gains: Gains, fp: FixedPoint) -> dict:
    """Everything the templates need, as strings."""
    inputs_sha = hashlib.sha256(selection_bytes(gains, fp.balance_name, fp.steering_name)).hexdigest()
    signals = []
    for name, s in fp.signals.items():
        signals.append(
            {
                "name": name,
                "NAME": name.upper(),
                "frac": str(s.frac),
                "lim": str(s.limit_q),
                "bound": _f(s.bound),
                "bound_cfloat": _cfloat(s.bound),
                "unit": UNITS[name],
                "lsb": _f(2.0 ** -s.frac, 4),
                "clamp_doc": "clamped on entry" if s.clamped else "full int16 range proven safe: not clamped",
            }
        )
    bal = gains.controller(fp.balance_name)
    psi = fp.signals["psi"]
    ctx = {
        "version": __version__,
        "regenerate": regenerate_hint(gains),
        "inputs_sha256": inputs_sha,
        "gains_sha256": gains.sha256,
        "robot": gains.robot.name,
        "robot_file": gains.robot.file,
        "T_us": str(int(round(gains.T * 1e6))),
        "T": _f(gains.T),
        "pwm_top": str(gains.actuator.pwm_top),
        "supply": _f(gains.actuator.supply_voltage),
        "limit": _f(gains.actuator.limit),
        "duty_limit": str(fp.duty_limit),
        "duty_frac": str(fp.duty_frac),
        "duty_one": str(2**fp.duty_frac),
        "duty_limit_q": str(fp.duty_limit * 2**fp.duty_frac),
        "duty_scale_cfloat": _cfloat(2.0**fp.duty_frac),
        "duty_per_volt": _f(fp.duty_per_volt),
        "half_duty_per_volt": _f(fp.duty_per_volt / 2),
        "sigma_out_frac": str(fp.sigma_out_frac),
        "error_bound": _f(fp.error_bound, 3),
        "sigma_out_scale": _cfloat(2.0**fp.sigma_out_frac),
        "signals": signals,
        "balance": _law_context("bal", fp.balance, fp, bal),
        "has_steering": fp.steering is not None,
        "mix_i16": fp.mix_bound <= 32767,
        "mix_bound": str(fp.mix_bound),
        "tanh_lut": [str(v) for v in fp.tanh_lut],
        "tanh_segments": str(TANH_LUT_SEGMENTS),
        "tanh_range": _f(TANH_LUT_RANGE),
        "tanh_t_frac": str(TANH_T_FRAC),
        "tanh_seg_shift": str(TANH_T_FRAC - int(math.log2(TANH_LUT_SEGMENTS / TANH_LUT_RANGE))),
        "tanh_t_cap": str(int(TANH_LUT_RANGE * 2**TANH_T_FRAC) - 1),
        "stable_at_T": "yes" if bal.stable_at_T else "NO (rendered with --force)",
        "safety": {
            "tip_over_q": str(psi.to_q(gains.safety.tip_over)),
            "tip_over": _f(gains.safety.tip_over),
            "arm_max_q": str(psi.to_q(gains.safety.arm_max_pitch)),
            "arm_max": _f(gains.safety.arm_max_pitch),
            "link_timeout": str(gains.safety.link_timeout),
        },
        "est": _estimator_context(gains, fp),
        "cal": {
            "log2": str(fp.estimator.cal_log2),
            "n": str(2**fp.estimator.cal_log2),
            "time": _f(2**fp.estimator.cal_log2 * gains.T),
            "gyro_range": str(fp.estimator.cal_gyro_range),
            "acc_range": str(fp.estimator.cal_acc_range),
            "still_rate": _f(gains.estimator.settings.still_rate),
            "still_acc": _f(gains.estimator.settings.still_acc),
        },
    }
    if fp.steering is not None:
        st = gains.controller(fp.steering_name)
        ctx["steering"] = _law_context("st", fp.steering, fp, st)
        ctx["steering_stable"] = "yes" if st.stable_at_T else "NO (rendered with --force)"
    ctx["b"] = board_context(gains, fp)  # the [board] table: twsbr_board.h
    ctx["guard"] = guard_context(gains, fp)  # the runtime's guards: twsbr_params.h
    return ctx


def render_files(gains: Gains, fp: FixedPoint) -> dict[str, str]:
    """Render every controller output to text (nothing written)."""
    ctx = build_context(gains, fp)
    env = environment()
    return {out: env.get_template(out + ".j2").render(**ctx, output=out) for out in CONTROLLER_OUTPUTS}


def protocol_context() -> dict:
    """Template context of the protocol codec (codegen/protocol.py)."""
    from dataclasses import asdict

    from . import protocol as pr

    canonical = json.dumps({"schema": [asdict(m) for m in pr.SCHEMA], "status": pr.STATUS, "faults": pr.FAULTS,
                            "modes": pr.MODES, "caps": pr.CAPS, "resets": pr.RESETS, "gain_one": pr.GAIN_ONE},
                           sort_keys=True).encode()
    messages = []
    for m in pr.SCHEMA:
        fields, off = [], 0
        for name, typ in m.fields:
            at = f"p + {off}" if off else "p"
            if typ == "u8":
                read, write = f"p[{off}]", f"p[{off}] = m->u.{m.name}.{name}"
            elif typ == "u16":
                read, write = f"twsbr_rd16({at})", f"twsbr_wr16({at}, m->u.{m.name}.{name})"
            else:
                read, write = f"(int16_t)twsbr_rd16({at})", f"twsbr_wr16({at}, (uint16_t)m->u.{m.name}.{name})"
            fields.append({"name": name, "ctype": pr.CTYPE[typ], "read": read, "write": write, "offset": str(off)})
            off += pr.SIZES[typ]
        messages.append(
            {
                "name": m.name,
                "NAME": m.name.upper(),
                "id": m.id,
                "size": str(m.size),
                "side": "0" if m.direction == "host" else "1",
                "direction_doc": "harness -> firmware" if m.direction == "host" else "firmware -> harness",
                "doc": m.doc,
                "fields": fields,
                "hello": m.hello,
            }
        )
    return {
        "version": __version__,
        "inputs_sha256": hashlib.sha256(canonical).hexdigest(),
        "messages": messages,
        "payload_max": pr.PAYLOAD_MAX,
        "body_len": pr.BODY_LEN,
        "cobs_len": pr.COBS_LEN,
        "wire_len": pr.WIRE_LEN,
        "can_base": pr.CAN_BASE_ID,
        "status": [(k.upper(), v) for k, v in pr.STATUS.items()],
        "faults": [(k.upper(), v) for k, v in pr.FAULTS.items()],
        "modes": [(k.upper(), v) for k, v in pr.MODES.items()],
        "caps": [(k.upper(), v) for k, v in pr.CAPS.items()],
        "resets": [(k.upper(), v) for k, v in pr.RESETS.items()],
        "gain_one": pr.GAIN_ONE,
    }


PROTOCOL_OUTPUTS = ("twsbr_proto.h", "twsbr_proto.c")


def render_protocol_files() -> dict[str, str]:
    ctx = protocol_context()
    env = environment()
    return {out: env.get_template(out + ".j2").render(**ctx, output=out) for out in PROTOCOL_OUTPUTS}


@dataclass(frozen=True)
class Sources:
    """Rendered C sources: the directory, its files, and the SHA-256 their headers name."""

    dir: Path
    paths: tuple[Path, ...]
    inputs_sha256: str


def render(gains: Gains, fp: FixedPoint, outdir: str | Path) -> Sources:
    """Render the controller pair and the protocol codec and write them atomically into ``outdir``."""
    outdir = Path(outdir)
    files = {**render_files(gains, fp), **render_protocol_files()}
    paths = tuple(write_atomic(outdir / name, text) for name, text in files.items())
    inputs = hashlib.sha256(selection_bytes(gains, fp.balance_name, fp.steering_name)).hexdigest()
    return Sources(outdir, paths, inputs)
