"""``ara-jax tune CONFIG``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._errors import ConfigError
from ..config.gains import write_gains
from ..config.load import load_raw
from ..config.schema import apply_override, cfg_kinds, key_spec, key_unit, resolve
from ..config.sweep import sweep_axes
from ..config.tune import TuneSpec, check_tune, tune_hash
from ..io.files import prepare_out_dir, save_figure, write_csv
from ..sim.loops import LOOPS, loop_of
from ..sim.params import apply_axes
from .envelope import envelope_table, plot_envelope
from .figures import plot_errors
from .run import run
from .tuning import TuneResult, tune_config

__all__ = ["tune", "run_tune_command"]


def tune(
    raw: dict,
    spec: TuneSpec,
    out: Path | None = None,
    resume: bool = False,
    progress=print,
    on_step=None,
    keep=None,
    programs=None,
    threads: int | None = None,
) -> TuneResult:
    """Tune (:func:`~ara_jax.app.tuning.tune_config`, which says what ``resume``, ``on_step``,
    ``programs`` and ``threads`` do); with ``out`` write tuned.json, history.csv, tuning.png, the
    before/after plot and, for a structure search, structure.csv and structure.png."""
    res = tune_config(raw, spec, out, resume, progress, on_step, keep, programs, threads)
    if out is not None:
        _write_outputs(Path(out), res, spec, res.structure, res.before_raw)
    return res


def run_tune_command(args, progress=print) -> int:
    threads = getattr(args, "threads", None)
    if threads is not None and threads < 1:
        raise ConfigError(f"--threads: expected an integer >= 1, got {threads}")
    raw = load_raw(args.config, args.set or (), args.gains)
    cfg, spec = check_tune(raw)  # every problem, before anything is computed or written
    out = prepare_out_dir(args.out, force=getattr(args, "force", False))
    if args.resume and finished(out, raw):
        progress(
            f"already finished: {out}/tuned.json is this config's tuned result; it and the "
            "other files are left as they are (run without --resume to tune again)"
        )
        return 0
    progress(
        f"tune ({spec.method}): {len(spec.params)} parameter keys, {spec.train.size} train / "
        f"{spec.validate.size} validation scenarios, {spec.steps} steps -> {out}/"
    )
    interrupts = getattr(args, "interrupts", None)
    keep = interrupts.keep if interrupts is not None else None
    res = tune(raw, spec, out, resume=args.resume, progress=progress, keep=keep, threads=threads)
    m = res.gains["metrics"]
    b, a = m["before"]["validate"], m["after"]["validate"]
    t = res.gains["provenance"]["timing"]
    if "gradient_over_forward" in t:
        progress(
            f"one gradient step = {t['gradient_over_forward']:.2f} x one forward pass; "
            f"gradient compiled in {t['compile_gradient_s']:.1f} s"
        )

    def val(v, unit):
        return "n/a (every scenario diverged)" if v is None else f"{v:.6g} {unit}"

    if "holdout" in m["before"]:
        for line in holdout_table(m["before"]["holdout"], m["after"]["holdout"]):
            progress(line)
    if res.gains.get("envelope"):
        for line in envelope_table(res.gains["envelope"]):
            progress(line)
    if "ee_error_rms_settled_mean" in b:  # a free base: the end effector's error
        what, key, unit = "end-effector", "ee_error_rms_settled_mean", "m"
        over = "scenarios"
    else:
        what, key, unit, over = "", "rms_error_settled_mean", "rad", "scenarios and joints"
    print(
        f"validation settled {what + ' ' if what else ''}RMS error (mean over {over}): "
        f"before {val(b[key], unit)}, after {val(a[key], unit)}; "
        f"tuned gains in {out}/tuned.json"
    )
    return 0


def finished(out: Path, raw: dict) -> bool:
    """Whether ``out`` holds the finished run of ``raw`` (its tuned.json names the same config and
    ``[tune]``): what ``--resume`` leaves alone."""
    import json

    try:
        doc = json.loads((Path(out) / "tuned.json").read_text())
        return doc["provenance"]["tune_sha256"] == tune_hash(raw)
    except (OSError, ValueError, KeyError, TypeError):
        return False


def holdout_table(before: dict, after: dict) -> list[str]:
    """The held-out report as text lines: settled RMS error per joint (median, 95th percentile,
    worst), the worst |e| of the whole run and divergences, before and after."""

    def fmt(v):
        if v is None:
            return "n/a"
        return f"{v:.4g}" if isinstance(v, float) else "/".join(f"{x:.4g}" for x in v)

    if "ee_error_rms_settled_median" in before:  # a free base
        lines = [
            f"held-out set ({before['scenarios']} scenarios), settled end-effector RMS error (m):",
            "           median      p95         worst       body max (m)  tilt max (rad)  diverged",
        ]
        for name, d in (("before", before), ("after", after)):
            cols = [fmt(d[f"ee_error_rms_settled_{s}"]) for s in ("median", "p95", "worst")]
            cols += [fmt(d["base_position_error_max_worst"]), fmt(d["tilt_max_worst"])]
            lines.append(
                f"  {name:7s}  " + "  ".join(f"{c:10s}" for c in cols[:3])
                + f"  {cols[3]:12s}  {cols[4]:14s}  {d['diverged']}"
            )  # fmt: skip
        return lines
    lines = [
        f"held-out set ({before['scenarios']} scenarios), settled RMS error per joint (rad):",
        "           median              p95                 worst               "
        "worst max |e|       diverged",
    ]
    for name, d in (("before", before), ("after", after)):
        cols = [fmt(d[f"rms_error_settled_{s}"]) for s in ("median", "p95", "worst")]
        cols.append(fmt(d.get("max_abs_error_worst")))
        lines.append(f"  {name:7s}  " + "  ".join(f"{c:18s}" for c in cols) + f"  {d['diverged']}")
    return lines


def scenario_raw(raw: dict, axes, values) -> dict:
    """The raw config of one scenario of a set: each axis's value set into ``raw`` as ``--set``
    would, an integer key's (``sensor.seed``) as an integer (a set's values come as floats)."""
    kinds = cfg_kinds(resolve(raw))
    for a, x in zip(axes, values):
        f = key_spec(a.base_key, kinds)
        raw = apply_override(
            raw, a.key, round(x) if f is not None and f.kind == "int" else float(x)
        )
    return raw


def _write_outputs(out: Path, res: TuneResult, spec: TuneSpec, structure, before_raw):
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    write_gains(out / "tuned.json", res.gains)
    keys = ["step", "train_loss", "val_loss", "grad_norm", "wall_s", "step_s", "step_cpu_s"]
    write_csv(out / "history.csv", keys, [[h.get(k, "") for k in keys] for h in res.history])
    fig, ax = plt.subplots(figsize=(8, 4.5))
    steps = [h["step"] for h in res.history]
    ax.semilogy(steps, [h["train_loss"] for h in res.history], label="train")
    ax.semilogy(steps, [h["val_loss"] for h in res.history], label="validation")
    ax.set_xlabel("step" if spec.method == "gradient" else "generation")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # steps are whole numbers
    loop = LOOPS["prescribed"] if res.tree is None else loop_of(res.tree)
    unit = loop.tracking_unit
    if spec.aggregate == "regret":  # a ratio to the baseline's losses
        ax.set_ylabel("regret loss (1 = the baseline's gains)")
    else:
        ax.set_ylabel(f"loss ({unit}, plus the weighted torque terms)")
    ax.set_title(f"Tuning ({spec.method}): loss")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, out / "tuning.png")
    if res.gains.get("envelope"):
        save_figure(plot_envelope(res.gains["envelope"]), out / "envelope.png")
    if structure:
        write_csv(
            out / "structure.csv",
            ["nodes", "best_val_loss", "train_loss", "steps"],
            [[s["nodes"], s["best_val_loss"], s["train_loss"], s["steps"]] for s in structure],
        )
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot([s["nodes"] for s in structure], [s["best_val_loss"] for s in structure], "o-")
        ax.set_xlabel("RBF nodes")
        ax.set_ylabel("best validation loss")
        ax.grid(alpha=0.3)
        save_figure(fig, out / "structure.png")
    # Before/after tracking on the first validation scenario.
    v0 = spec.validate.values()[0]
    trs = {
        "paper settings": run(resolve(scenario_raw(before_raw, spec.validate.axes, v0))).trajectory
    }
    axes = sweep_axes(res.cfg, spec.validate, "tune.validate")
    trs["tuned"] = run(res.cfg, params=apply_axes(res.tree, axes, np.asarray(v0))).trajectory
    where = ", ".join(
        f"{a.key} = {x:.4g}{' ' + key_unit(a.key) if key_unit(a.key) else ''}"
        for a, x in zip(spec.validate.axes, v0)
    )
    fig = plot_errors(
        trs,
        f"Validation scenario 0: tracking error before and after tuning\n({where})",
        settle_time=float(resolve(before_raw)["sim.settle_time"]),
    )
    save_figure(fig, out / "before_after.png")
