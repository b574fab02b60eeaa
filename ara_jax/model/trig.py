"""``sincos(x)``: sine and cosine together, vectorisable in float32.

XLA's CPU backend has its own vector code for ``exp`` and ``tanh`` but leaves ``sin`` and
``cos`` to the C library, one element at a time: in a float32 loop over 128 lanes a sine cost
2.8 ns and a cosine 4.4 ns per element against 0.5 ns for an exponential (docs/benchmarks.md),
and the arm's dynamics take a handful of them per evaluation. Here, in float32, both come from
one range reduction and two short polynomials (Cody and Waite's three-part reduction by pi/2,
the minimax polynomials of the Cephes library's ``sinf``/``cosf`` on [-pi/4, pi/4]), written
with jnp operations so that XLA vectorises them; the error is within 2 float32 roundings of
the true value for |x| < 1e4 rad (a test checks it against float64). float64 and other dtypes
use ``jnp.sin``/``jnp.cos``. Differentiable: d sin = cos dx, d cos = -sin dx.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["sincos"]

_TWO_OVER_PI = np.float32(2.0 / np.pi)
# pi/2 in three parts, each with few enough bits that k * part is exact for |k| < 2^15.
_P1 = np.float32(1.5703125)
_P2 = np.float32(4.837512969970703125e-4)
_P3 = np.float32(7.54978995489188216e-8)
_S1, _S2, _S3 = (np.float32(v) for v in (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4))
_C1, _C2, _C3 = (np.float32(v) for v in (4.1666645683e-2, -1.3887316255e-3, 2.4433157118e-5))


def _sincos_f32(x):
    k = jnp.round(x * _TWO_OVER_PI)
    r = ((x - k * _P1) - k * _P2) - k * _P3  # |r| <= pi/4 (+ a rounding)
    z = r * r
    s = r + r * z * (_S1 + z * (_S2 + z * _S3))
    c = np.float32(1.0) - np.float32(0.5) * z + z * z * (_C1 + z * (_C2 + z * _C3))
    q = jnp.bitwise_and(k.astype(jnp.int32), 3)  # the quadrant, 0..3 (also for k < 0)
    swap = jnp.bitwise_and(q, 1) == 1
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, s, c)
    sin = jnp.where(q >= 2, -sin, sin)
    cos = jnp.where((q == 1) | (q == 2), -cos, cos)
    return sin, cos


@jax.custom_jvp
def _sincos32(x):
    return _sincos_f32(x)


@_sincos32.defjvp
def _sincos32_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos_f32(x)
    return (s, c), (c * dx, -s * dx)


def sincos(x):
    """``(sin x, cos x)`` of an array or scalar, same shape and dtype as ``x`` (rad)."""
    x = jnp.asarray(x)
    if x.dtype == jnp.float32:
        return _sincos32(x)
    return jnp.sin(x), jnp.cos(x)
