"""``ara-jax tune CONFIG``."""

from __future__ import annotations

from ..config.load import load_raw
from ..config.schema import resolve
from ..io.files import prepare_out_dir
from ..tune.spec import parse_tune

__all__ = ["run_tune_command"]


def run_tune_command(args, progress=print) -> int:
    from ..tune.tune import tune

    raw = load_raw(args.config, args.set or (), args.gains)
    cfg = resolve(raw)
    spec = parse_tune(raw, cfg)
    out = prepare_out_dir(args.out, force=getattr(args, "force", False))
    progress(
        f"tune ({spec.method}): {len(spec.params)} parameter keys, {spec.train.size} train / "
        f"{spec.validate.size} validation scenarios, {spec.steps} steps -> {out}/"
    )
    res = tune(raw, spec, out, resume=args.resume, progress=progress)
    m = res.gains["metrics"]
    b, a = m["before"]["validate"], m["after"]["validate"]
    t = res.gains["provenance"]["timing"]
    if "gradient_over_forward" in t:
        progress(
            f"one gradient step = {t['gradient_over_forward']:.2f} x one forward pass; "
            f"gradient compiled in {t['compile_gradient_s']:.1f} s"
        )

    def rad(v):
        return "n/a (every scenario diverged)" if v is None else f"{v:.6g} rad"

    if "holdout" in m["before"]:
        for line in holdout_table(m["before"]["holdout"], m["after"]["holdout"]):
            progress(line)
    print(
        f"validation settled RMS error (mean over scenarios and joints): "
        f"before {rad(b['rms_error_settled_mean'])}, after {rad(a['rms_error_settled_mean'])}; "
        f"tuned gains in {out}/tuned.json"
    )
    return 0


def holdout_table(before: dict, after: dict) -> list[str]:
    """The held-out report as text lines: settled RMS error per joint (median, 95th percentile,
    worst) and divergences, before and after."""

    def fmt(v):
        return "n/a" if v is None else "/".join(f"{x:.4g}" for x in v)

    lines = [
        f"held-out set ({before['scenarios']} scenarios), settled RMS error per joint (rad):",
        "           median              p95                 worst               diverged",
    ]
    for name, d in (("before", before), ("after", after)):
        cols = [fmt(d[f"rms_error_settled_{s}"]) for s in ("median", "p95", "worst")]
        lines.append(f"  {name:7s}  " + "  ".join(f"{c:18s}" for c in cols) + f"  {d['diverged']}")
    return lines
