"""``ara-jax demo`` (``make demo``): the main job on the embedded defaults.

It reproduces the paper's section 7 into ``out/``; the sweep and tuning stages follow it where
those commands exist.
"""

from __future__ import annotations

from pathlib import Path

from .payload import payload_study
from .reproduce import reproduce

__all__ = ["demo"]


def demo(out: Path, configs: Path, progress=print) -> None:
    out = Path(out)
    progress("== 1. reproduction of the paper's section 7 ==")
    reproduce(out, configs, progress=progress)
    progress("== 2. payload sweep: adaptive RBF against robust ==")
    payload_study(out / "payload_sweep", configs.parent / "payload_sweep.toml", progress=progress)
