"""Case 7.2 as a compiled scalar loop: Numba, ``@njit(fastmath=True)``, one trajectory at a time
(its 76 states in registers and small local arrays), ``prange`` over trajectories: what a
Python user reaches for when NumPy is too slow. float32 throughout (every constant a float32,
so nothing is promoted to float64)."""

import time

import numba
import numpy as np
from case72 import (
    AMP,
    CENTRES,
    COUL,
    DT,
    GAMMA_C,
    GAMMA_G,
    GAMMA_M,
    KI,
    KP,
    KS,
    MU,
    Q0,
    W_REF,
    WIDTH,
    G,
    lumped_p,
)
from numba import njit, prange

f4 = np.float32
_C = CENTRES.astype(f4)
_AMP = AMP.astype(f4)
_Q0 = Q0.astype(f4)
_MU, _KP, _KI, _KS, _COUL, _G = f4(MU), f4(KP), f4(KI), f4(KS), f4(COUL), f4(G)
_GM, _GC, _GG = f4(GAMMA_M), f4(GAMMA_C), f4(GAMMA_G)
_INV2B2 = f4(1.0 / (2.0 * WIDTH**2))
_H, _HALF = f4(DT), f4(0.5 * DT)
_TWO = f4(2.0)


@njit(fastmath=True)
def _sign(x):
    return f4(1.0) if x > 0 else (f4(-1.0) if x < 0 else f4(0.0))


@njit(fastmath=True, inline="always")
def _field(t, p, y, out, c, amp, xM, xC):
    """One trajectory's right-hand side: y and out are (76,) float32, xM and xC (7,) float32
    scratch (allocated once per trajectory: nothing is allocated in the loop); the small
    vectors are scalars, so they stay in registers. Returns e1^2, e2^2."""
    s = np.float32(np.sin(W_REF * t))
    co = np.float32(np.cos(W_REF * t))
    wr = f4(W_REF)
    e0 = amp[0] * s - y[0]
    e1 = amp[1] * s - y[1]
    de0 = amp[0] * wr * co - y[2]
    de1 = amp[1] * wr * co - y[3]
    r0 = de0 + _MU * e0
    r1 = de1 + _MU * e1
    dqr0 = amp[0] * wr * co + _MU * e0
    dqr1 = amp[1] * wr * co + _MU * e1
    ddqr0 = -amp[0] * wr * wr * s + _MU * de0
    ddqr1 = -amp[1] * wr * wr * s + _MU * de1
    for i in range(7):
        a0 = y[0] - c[i]
        a1 = y[1] - c[i]
        b0 = y[2] - c[i]
        b1 = y[3] - c[i]
        din = a0 * a0 + a1 * a1
        xM[i] = np.exp(-din * _INV2B2)
        xC[i] = np.exp(-(din + b0 * b0 + b1 * b1) * _INV2B2)
    m00 = m01 = m10 = m11 = f4(0.0)
    c00 = c01 = c10 = c11 = f4(0.0)
    g0 = g1 = f4(0.0)
    for i in range(7):
        m00 += y[6 + i] * xM[i]
        m01 += y[13 + i] * xM[i]
        m10 += y[20 + i] * xM[i]
        m11 += y[27 + i] * xM[i]
        c00 += y[34 + i] * xC[i]
        c01 += y[41 + i] * xC[i]
        c10 += y[48 + i] * xC[i]
        c11 += y[55 + i] * xC[i]
        g0 += y[62 + i] * xM[i]
        g1 += y[69 + i] * xM[i]
    tau0 = m00 * ddqr0 + m01 * ddqr1 + c00 * dqr0 + c01 * dqr1 + g0
    tau1 = m10 * ddqr0 + m11 * ddqr1 + c10 * dqr0 + c11 * dqr1 + g1
    tau0 += _KP * r0 + _KI * y[4] + _KS * _sign(r0)
    tau1 += _KP * r1 + _KI * y[5] + _KS * _sign(r1)
    for i in range(7):
        out[6 + i] = _GM * r0 * ddqr0 * xM[i]
        out[13 + i] = _GM * r0 * ddqr1 * xM[i]
        out[20 + i] = _GM * r1 * ddqr0 * xM[i]
        out[27 + i] = _GM * r1 * ddqr1 * xM[i]
        out[34 + i] = _GC * r0 * dqr0 * xC[i]
        out[41 + i] = _GC * r0 * dqr1 * xC[i]
        out[48 + i] = _GC * r1 * dqr0 * xC[i]
        out[55 + i] = _GC * r1 * dqr1 * xC[i]
        out[62 + i] = _GG * r0 * xM[i]
        out[69 + i] = _GG * r1 * xM[i]
    c2 = np.cos(y[1])
    s2 = np.sin(y[1])
    c1 = np.cos(y[0])
    c12 = np.cos(y[0] + y[1])
    M11 = p[0] + p[1] + _TWO * p[2] * c2
    M12 = p[1] + p[2] * c2
    M22 = p[1]
    hh = p[2] * s2
    dq0, dq1 = y[2], y[3]
    Cdq1 = -hh * dq1 * dq0 - hh * (dq0 + dq1) * dq1
    Cdq2 = hh * dq0 * dq0
    G1 = _G * (p[3] * c1 + p[4] * c12)
    G2 = _G * p[4] * c12
    b1 = tau0 - _COUL * _sign(dq0) - Cdq1 - G1
    b2 = tau1 - _COUL * _sign(dq1) - Cdq2 - G2
    det = M11 * M22 - M12 * M12
    out[0] = dq0
    out[1] = dq1
    out[2] = (M22 * b1 - M12 * b2) / det
    out[3] = (M11 * b2 - M12 * b1) / det
    out[4] = r0
    out[5] = r1
    return e0 * e0, e1 * e1


@njit(fastmath=True)
def _trajectory(p, n_steps, c, amp, q0, out_e2):
    y = np.zeros(76, f4)
    y[0] = q0[0]
    y[1] = q0[1]
    k1 = np.empty(76, f4)
    k2 = np.empty(76, f4)
    yp = np.empty(76, f4)
    xM = np.empty(7, f4)
    xC = np.empty(7, f4)
    s0 = f4(0.0)
    s1 = f4(0.0)
    for n in range(n_steps):
        t = n * DT
        a0, a1 = _field(t, p, y, k1, c, amp, xM, xC)
        for i in range(76):
            yp[i] = y[i] + _H * k1[i]
        b0, b1 = _field(t + DT, p, yp, k2, c, amp, xM, xC)
        for i in range(76):
            y[i] += _HALF * (k1[i] + k2[i])
        s0 += _HALF * (a0 + b0)
        s1 += _HALF * (a1 + b1)
    out_e2[0] = s0
    out_e2[1] = s1


@njit(fastmath=True, parallel=True)
def _batch(p, n_steps, c, amp, q0, e2):
    for b in prange(p.shape[0]):
        _trajectory(p[b], n_steps, c, amp, q0, e2[b])


def simulate(B: int, t_final: float, threads: int | None = None):
    """Returns (rms_error (B, 2), wall_s); ``threads``: Numba's thread count (default: all)."""
    p = lumped_p(B).astype(f4)
    n_steps = int(round(t_final / DT))
    e2 = np.zeros((B, 2), f4)
    numba.set_num_threads(threads or numba.config.NUMBA_NUM_THREADS)
    _batch(p[:1], 1, _C, _AMP, _Q0, e2[:1])  # compile (and warm) outside the timing
    t0 = time.perf_counter()
    _batch(p, n_steps, _C, _AMP, _Q0, e2)
    wall = time.perf_counter() - t0
    return np.sqrt(e2 / f4(n_steps * DT)), wall
