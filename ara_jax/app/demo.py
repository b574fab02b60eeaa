"""``ara-jax demo`` (``make demo``): the main job on the embedded defaults.

1. reproduces the paper's section 7 into ``out/`` (Figs. 5-10, summary.md);
2. runs the payload sweep, adaptive RBF against robust (``out/payload_sweep/``);
3. runs a short tuning study and writes ``out/tuned.json``.
"""

from __future__ import annotations

from pathlib import Path

from ..io.files import mark_out_dir
from .payload import payload_study
from .reproduce import reproduce

__all__ = ["demo"]


def demo(out: Path, configs: Path, progress=print) -> None:
    out = mark_out_dir(out)
    progress("== 1. reproduction of the paper's section 7 ==")
    reproduce(out, configs, progress=progress)
    progress("== 2. payload sweep: adaptive RBF against robust ==")
    payload_study(out / "payload_sweep", configs.parent / "payload_sweep.toml", progress=progress)
    progress("== 3. a short tuning run (experiments/tune_paper.toml, shortened) ==")
    short_tuning(out, configs.parent / "tune_paper.toml", progress=progress)


#: The demo's tuning run: the shipped study, cut to a few steps and fewer scenarios so that it
#: takes about a minute; ``ara-jax tune experiments/tune_paper.toml`` runs it in full.
SHORT_TUNING = [
    "tune.steps=6",
    "tune.train.samples=8",
    "tune.validate.samples=3",
    "tune.t_final=2.0",
    "tune.checkpoint_every=3",
]


def short_tuning(out: Path, config: Path, progress=print) -> None:
    import shutil

    from ..config.load import load_raw
    from ..config.schema import resolve
    from ..config.tune import parse_tune
    from ..io.files import atomic_write_bytes
    from .tune import tune

    raw = load_raw(config, SHORT_TUNING)
    spec = parse_tune(raw, resolve(raw))
    tdir = out / "tuning"
    if tdir.exists():
        shutil.rmtree(tdir)  # a demo starts afresh; ara-jax tune --resume continues a study
    res = tune(raw, spec, tdir, progress=progress)
    atomic_write_bytes(out / "tuned.json", (tdir / "tuned.json").read_bytes())
    m = res.gains["metrics"]
    if res.gains.get("envelope"):  # where the gains hold against the paper's
        from .envelope import envelope_table

        for line in envelope_table(res.gains["envelope"]):
            progress(line)
    progress(
        "validation settled RMS error (mean over scenarios and joints): "
        f"paper settings {m['before']['validate']['rms_error_settled_mean']:.5f} rad, "
        f"tuned {m['after']['validate']['rms_error_settled_mean']:.5f} rad; "
        f"gains in {out}/tuned.json"
    )
