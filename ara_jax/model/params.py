"""The arm's parameters as a table of the parameter tree (``[plant]``, ``[controller.model]``),
and the plant module they build."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._declare import NONNEG, POS, Spec, choice, param
from .plants import AbstractPlant, LumpedArm, PhysicalArm, bar_inertia

__all__ = ["PlantParams", "PLANT_CONFIG_KEYS", "build_plant"]

Leaf = Float[Array, "..."]


class PlantParams(eqx.Module):
    """``[plant]`` (and ``[controller.model]``): the arm's parameters, as docs/config.md.

    ``model`` (static) is "lumped" (Table 2's ``p`` (5,), ``l`` (2,) m, ``payload_izz`` kg m^2)
    or "physical" (bars: ``m`` kg, ``l``, ``w``, ``h`` m, ``lc`` m, ``mount`` (3,) m, each (2,)
    but ``mount``); both have ``payload_mass`` kg and ``g`` m/s^2. A model's other fields are None.
    """

    model: str = choice(("physical", "lumped"), "lumped", doc="rigid bars, or Table 2's lumped p")
    payload_mass: Leaf = param(
        "float", unit="kg", default=0.0, doc="a point mass at the end effector", **NONNEG
    )
    g: Leaf = param("float", unit="m/s^2", default_text="the preset's (9.81)", **NONNEG)
    p: Leaf | None = param("vec", 5, optional=True, default_text="the preset's",
                           doc="lumped: p1..p3 kg m^2, p4, p5 kg m")  # fmt: skip
    l: Leaf | None = param(optional=True, unit="m", default_text="the preset's", **POS)
    payload_izz: Leaf | None = param(
        "float", optional=True, unit="kg m^2", default_text="0 (a point mass)", **NONNEG
    )
    m: Leaf | None = param(optional=True, unit="kg", default_text="the preset's", **POS)
    w: Leaf | None = param(optional=True, unit="m", default_text="the preset's", **POS)
    h: Leaf | None = param(optional=True, unit="m", default_text="the preset's", **POS)
    lc: Leaf | None = param(optional=True, unit="m", default_text="half of l (mid-length)", **POS)
    mount: Leaf | None = param("vec", 3, optional=True, unit="m", default_text="[0, 0, 0]")


#: ``[plant]`` keys that are no field of the tree: the preset the other keys default to.
PLANT_CONFIG_KEYS = {
    "preset": Spec(
        "str", choices=("table2", "paper_7_2"), numeric=False, default="paper_7_2",
        doc="the arm the other keys default to (paper_7_2 is lumped, table2 physical)",
    ),
}  # fmt: skip


def build_plant(p: PlantParams, dtype) -> AbstractPlant:
    """The plant module of ``p``: a :class:`LumpedArm` or a :class:`PhysicalArm` (its bars'
    inertias from Eq. 53)."""
    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    if p.model == "physical":
        m, l, w, h = a(p.m), a(p.l), a(p.w), a(p.h)
        inertia = jnp.stack([bar_inertia(m[i], l[i], w[i], h[i]) for i in range(2)])  # Eq. 53
        return PhysicalArm(
            m=m,
            l=l,
            w=w,
            h=h,
            lc=a(p.lc),
            inertia=inertia,
            payload_mass=a(p.payload_mass),
            payload_inertia=jnp.zeros((3, 3), dtype),
            g=a(p.g),
            mount=a(p.mount),
        )
    return LumpedArm(
        p=a(p.p), l=a(p.l), payload_mass=a(p.payload_mass), payload_izz=a(p.payload_izz), g=a(p.g)
    )
