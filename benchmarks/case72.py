"""The benchmark's problem, shared by its implementations: the paper's case 7.2 closed loop
(docs/paper.md): the adaptive RBF controller (seven nodes per input, exact sign) on the lumped
two-link arm with 25 sgn(dq) N m of Coulomb friction, the reference 0.2 and 0.3 rad at 0.5 Hz,
Heun's method at dt = 2e-4 s. Scenario b carries a payload ``payloads(B)[b]`` (0 to 2 kg) at the
end effector of the 1 m links, so every trajectory differs.

State of one trajectory (76 numbers): q (2), dq (2), z (2, the integral of r), the RBF weights
W_M (2 x 2 x 7), W_C (2 x 2 x 7), W_G (2 x 7), and the running integral of e^2 (2).
"""

import numpy as np

P_7_2 = np.array([2.9, 1.9, 1.3, 39.0 / 9.81, 42.0 / 9.81])  # lumped p1..p5 (docs/paper.md)
CENTRES = np.array([-1.3, -1.2, -0.6, 0.0, 0.6, 1.1, 1.6])
WIDTH = 14.0
GAMMA_M, GAMMA_C, GAMMA_G = 6.0, 13.0, 7.0
KP, KI, KS, MU, COUL = 90.0, 90.0, 20.0, 3.0, 25.0
AMP = np.array([0.2, 0.3])
W_REF = np.pi  # rad/s: 0.5 Hz
Q0 = np.array([0.1, 0.11])
G = 9.81
DT = 2e-4


def payloads(B: int) -> np.ndarray:
    return np.linspace(0.0, 2.0, B)


def lumped_p(B: int) -> np.ndarray:
    """(B, 5): a point payload m_p at the tip of 1 m links adds m_p to each of p1..p5."""
    return P_7_2[None, :] + payloads(B)[:, None]
