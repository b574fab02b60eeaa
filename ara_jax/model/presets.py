"""Plant presets from the paper (docs/paper.md §3.2 Table 2 and §7.2)."""

from __future__ import annotations

from .plants import TABLE2, LumpedArm, PhysicalArm, bar_inertia_diag, lumped_arm, physical_arm

__all__ = [
    "table2",
    "paper_7_2",
    "G_PAPER",
    "P_7_2",
    "table2_lumped_p",
]

#: g used throughout the paper, m/s^2.
G_PAPER = 9.81

#: The lumped parameters of section 7.2's "high uncertainty" plant (docs/paper.md reconstruction).
P_7_2 = (2.9, 1.9, 1.3, 39.0 / G_PAPER, 42.0 / G_PAPER)


def table2(payload_mass: float = 0.0, dtype=None) -> PhysicalArm:
    """Table 2's arm: l = 1 m, w = 0.2 m, h = 0.3 m, m = 1 kg per link, bar inertia (Eq. 53).

    The centre of mass is at mid-length; ``payload_mass`` (kg) is a point mass at the end effector.
    """
    return physical_arm(
        **{k: (v, v) for k, v in TABLE2.items()},
        payload_mass=payload_mass,
        g=G_PAPER,
        dtype=dtype,
    )


def paper_7_2(payload_mass: float = 0.0, dtype=None) -> LumpedArm:
    """Section 7.2's true plant: lumped ``p = [2.9, 1.9, 1.3, 39/g, 42/g]``, Table 2's lengths."""
    return lumped_arm(P_7_2, l=(1.0, 1.0), payload_mass=payload_mass, g=G_PAPER, dtype=dtype)


def table2_lumped_p():
    """Table 2's arm as lumped ``p`` (float64 NumPy), equal to ``lumped_from_physical(table2())``.

    Computed in NumPy so that configs resolve it exactly whatever JAX's precision mode.
    """
    import numpy as np

    m, l, w, h = (TABLE2[k] for k in ("m", "l", "w", "h"))
    lc = l / 2.0
    izz = bar_inertia_diag(m, l, w, h)[2]  # Eq. 53, about the joint axis
    return np.array(
        [izz + m * lc**2 + m * l**2, izz + m * lc**2, l * m * lc, m * lc + m * l, m * lc]
    )
