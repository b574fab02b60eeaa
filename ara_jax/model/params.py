"""The arm's parameters as a table of the parameter tree (``[plant]``, ``[controller.model]``),
and the plant module they build."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .plants import AbstractPlant, LumpedArm, PhysicalArm, bar_inertia

__all__ = ["PlantParams", "build_plant"]

Leaf = Float[Array, "..."]


class PlantParams(eqx.Module):
    """``[plant]`` (and ``[controller.model]``): the arm's parameters, as docs/config.md.

    ``model`` (static) is "lumped" (Table 2's ``p`` (5,), ``l`` (2,) m, ``payload_izz`` kg m^2)
    or "physical" (bars: ``m`` kg, ``l``, ``w``, ``h`` m, ``lc`` m, ``mount`` (3,) m, each (2,)
    but ``mount``); both have ``payload_mass`` kg and ``g`` m/s^2. A model's other fields are None.
    """

    model: str = eqx.field(static=True)
    payload_mass: Leaf
    g: Leaf
    p: Leaf | None = None
    l: Leaf | None = None
    payload_izz: Leaf | None = None
    m: Leaf | None = None
    w: Leaf | None = None
    h: Leaf | None = None
    lc: Leaf | None = None
    mount: Leaf | None = None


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
