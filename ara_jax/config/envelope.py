"""Where tuned gains are claimed to hold: a tuned.json's ``envelope`` block against a scenario.

``ara-jax tune`` writes the block (:func:`~ara_jax.app.tuning.envelope_block`): the axes and
ranges the gains were evaluated over against a baseline, and how they compared there.
:func:`envelope_check` reads it against the scenario (or every lane of a sweep) that
``simulate``, ``sweep`` and ``export-c`` run with ``--gains``: a lane is inside when each of
the block's axes lies within its range; the message names the axis and how far outside the
farthest lane is. A tuned.json without the block (written before envelopes) checks nothing.
"""

from __future__ import annotations

import numpy as np

from .schema import key_unit
from .sweep import Axis, SweepSpec, sweep_axes, sweep_base

__all__ = ["envelope_axes", "lane_values", "envelope_check", "ENVELOPE_TOLERANCE"]

#: How far past a range's end (a fraction of its width) still counts as inside: the ends are
#: written in decimal and a lane's value may be the same number after a round trip.
ENVELOPE_TOLERANCE = 1e-9


def envelope_axes(doc: dict) -> tuple[Axis, ...]:
    """The axes of a tuned.json's ``envelope`` block (() when it has none)."""
    env = doc.get("envelope") if isinstance(doc, dict) else None
    if not env:
        return ()
    return tuple(
        Axis(key=a["key"], start=float(a["start"]), stop=float(a["stop"]), num=int(a["num"]))
        for a in env["axes"]
    )


def lane_values(
    cfg: dict, axes: tuple[Axis, ...], spec: SweepSpec | None = None, values=None
) -> tuple[np.ndarray, np.ndarray]:
    """``(least, largest)``, each ``(N, len(axes))``: each lane's value of each envelope axis
    (a sweep's own column where the sweep, ``spec`` and its ``values`` (N, n_axes), has the
    axis, else the config's value; one lane without a sweep). An axis that sets a vector (every
    joint's Coulomb friction) gives its least and largest element."""
    n = 1 if values is None else int(np.shape(values)[0])
    tree = sweep_base(cfg, SweepSpec(axes=()))
    own = sweep_axes(cfg, SweepSpec(axes=axes), "envelope")
    least, largest = np.empty((n, len(axes))), np.empty((n, len(axes)))
    swept = {a.key: i for i, a in enumerate(spec.axes)} if spec is not None else {}
    for k, (ax, accs) in enumerate(zip(axes, own)):
        if ax.key in swept:
            least[:, k] = largest[:, k] = np.asarray(values, float)[:, swept[ax.key]]
        else:
            v = np.concatenate([np.ravel(np.asarray(acc.get(tree), float)) for acc in accs])
            least[:, k], largest[:, k] = v.min(), v.max()
    return least, largest


def envelope_check(
    doc: dict, cfg: dict, spec: SweepSpec | None = None, values=None
) -> tuple[np.ndarray | None, str | None]:
    """``(inside (N,) bool, message)`` for the gains ``doc`` on the lanes of ``cfg`` (a sweep's:
    ``spec`` and its ``values``): ``inside`` None and no message when the document has no
    envelope; the message (None when every lane is inside) names each axis some lane leaves
    and the farthest distance, in the axis's unit."""
    axes = envelope_axes(doc)
    if not axes:
        return None, None
    least, largest = lane_values(cfg, axes, spec, values)
    lo = np.array([a.start for a in axes])
    hi = np.array([a.stop for a in axes])
    tol = ENVELOPE_TOLERANCE * np.maximum(hi - lo, 1.0)
    below, above = lo - tol - least, largest - hi - tol
    inside = np.all((below <= 0) & (above <= 0), axis=1)
    if inside.all():
        return inside, None
    parts = []
    for k, a in enumerate(axes):
        unit = key_unit(a.key)
        u = f" {unit}" if unit else ""
        sides = ((above[:, k].max(), "above", a.stop), (below[:, k].max(), "below", a.start))
        for far, side, end in sides:
            if far > 0:
                parts.append(f"{a.key} {far + tol[k]:.4g}{u} {side} {end:g}{u}")
    n = len(inside)
    who = "the scenario lies" if n == 1 else f"{int((~inside).sum())} of {n} lanes lie"
    ranges = ", ".join(f"{a.key} [{a.start:g}, {a.stop:g}]" for a in axes)
    return inside, (
        f"--gains: {who} outside the gains' envelope ({ranges}), where they were compared "
        f"with their baseline: {'; '.join(parts)}"
    )
