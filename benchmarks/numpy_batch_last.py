"""Case 7.2 over a batch in NumPy, the batch last: every state is a contiguous (B,) row (the
layout a NumPy user writes for speed: each operation streams whole rows), Heun's method with a
Python loop over steps. The strongest plain-NumPy version we could write: no per-step
allocation of the state, sums over RBF nodes as matrix products over contiguous rows."""

import time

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


def simulate(B: int, t_final: float, dtype=np.float32):
    """Returns (rms_error (B, 2), wall_s of the step loop)."""
    f = np.dtype(dtype).type
    p = np.ascontiguousarray(lumped_p(B).T.astype(dtype))  # (5, B)
    c = CENTRES.astype(dtype)[:, None]  # (7, 1)
    n_steps = int(round(t_final / DT))
    h, half = f(DT), f(0.5 * DT)
    inv2b2 = f(1.0 / (2.0 * WIDTH**2))
    amp = AMP.astype(dtype)[:, None]
    # State: (76, B) in one array; views name its parts.
    y = np.zeros((76, B), dtype)
    y[0:2] = Q0.astype(dtype)[:, None]

    def parts(a):
        return (
            a[0:2],
            a[2:4],
            a[4:6],
            a[6:34].reshape(2, 2, 7, B),
            a[34:62].reshape(2, 2, 7, B),
            a[62:76].reshape(2, 7, B),
        )

    def field(t, y, out):
        q, dq, z, WM, WC, WG = parts(y)
        dy_q, dy_dq, dy_z, dWM, dWC, dWG = parts(out)
        s, co = np.sin(W_REF * t), np.cos(W_REF * t)
        qd = amp * f(s)
        dqd = amp * f(W_REF * co)
        ddqd = amp * f(-(W_REF**2) * s)
        e = qd - q
        de = dqd - dq
        r = de + f(MU) * e
        dq_r = dqd + f(MU) * e
        ddq_r = ddqd + f(MU) * de
        dq_in = (q[0] - c) ** 2 + (q[1] - c) ** 2  # (7, B)
        xM = np.exp(-dq_in * inv2b2)
        xC = np.exp(-(dq_in + (dq[0] - c) ** 2 + (dq[1] - c) ** 2) * inv2b2)
        Mh = np.einsum("kjib,ib->kjb", WM, xM)
        Ch = np.einsum("kjib,ib->kjb", WC, xC)
        Gh = np.einsum("kib,ib->kb", WG, xM)
        tau = (
            Mh[:, 0] * ddq_r[0]
            + Mh[:, 1] * ddq_r[1]
            + Ch[:, 0] * dq_r[0]
            + Ch[:, 1] * dq_r[1]
            + Gh
            + f(KP) * r
            + f(KI) * z
            + f(KS) * np.sign(r)
        )
        gr = f(GAMMA_M) * r
        dWM[...] = gr[:, None, None] * ddq_r[None, :, None] * xM[None, None]
        gr = f(GAMMA_C) * r
        dWC[...] = gr[:, None, None] * dq_r[None, :, None] * xC[None, None]
        dWG[...] = (f(GAMMA_G) * r)[:, None] * xM[None]
        c2, s2 = np.cos(q[1]), np.sin(q[1])
        c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
        M11 = p[0] + p[1] + f(2) * p[2] * c2
        M12 = p[1] + p[2] * c2
        M22 = p[1]
        hh = p[2] * s2
        Cdq1 = -hh * dq[1] * dq[0] - hh * (dq[0] + dq[1]) * dq[1]
        Cdq2 = hh * dq[0] * dq[0]
        G1 = f(G) * (p[3] * c1 + p[4] * c12)
        G2 = f(G) * p[4] * c12
        b1 = tau[0] - f(COUL) * np.sign(dq[0]) - Cdq1 - G1
        b2 = tau[1] - f(COUL) * np.sign(dq[1]) - Cdq2 - G2
        det = M11 * M22 - M12 * M12
        dy_q[...] = dq
        dy_dq[0] = (M22 * b1 - M12 * b2) / det
        dy_dq[1] = (M11 * b2 - M12 * b1) / det
        dy_z[...] = r
        return e * e

    k1 = np.empty_like(y)
    k2 = np.empty_like(y)
    yp = np.empty_like(y)
    e2 = np.zeros((2, B), dtype)
    t0 = time.perf_counter()
    for n in range(n_steps):
        t = n * DT
        a = field(t, y, k1)
        np.multiply(k1, h, out=yp)
        yp += y
        b = field(t + DT, yp, k2)
        k1 += k2
        k1 *= half
        y += k1
        e2 += half * (a + b)
    wall = time.perf_counter() - t0
    return np.sqrt(e2 / f(n_steps * DT)).T, wall
