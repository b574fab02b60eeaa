"""The free-flying robot as a MuJoCo model (MJCF text), for cross-checks and the benchmark
(docs/free_flight.md §5). Writes text only: MuJoCo is not imported.

The body gets a free joint (MuJoCo's ``qpos = [p, quat, q]``, ``qvel = [v (earth), w (body),
dq]``, the coordinates of :class:`~.floating.FreeState`), each link a hinge about its frame's z,
the payload a body welded to the last link's end; every rotor a site on the body with a
``general`` actuator whose gear ``[0, 0, 1, 0, 0, spin * yaw_coefficient]`` makes its control
the thrust (N) along the site's z; each joint a ``motor`` (N m). Contacts are off and no body
has a geom, so only the inertias given here act.
"""

from __future__ import annotations

import numpy as np

from .floating import Chain, FreeFlyer, Rotors

__all__ = ["to_mjcf", "arm_mjcf"]


def _v(x) -> str:
    return " ".join(repr(float(a)) for a in np.ravel(np.asarray(x, dtype=float)))


def _inertial(mass, pos, inertia) -> str:
    I = np.asarray(inertia, dtype=float)
    full = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    return f'<inertial pos="{_v(pos)}" mass="{float(mass)!r}" fullinertia="{_v(full)}"/>'


def to_mjcf(robot: FreeFlyer, rotors: Rotors, timestep: float = 1e-4, integrator: str = "RK4"):
    """MJCF text of ``robot`` with ``rotors``: actuators 0..k-1 the rotors' thrusts (N), then
    one motor per joint (N m); ``timestep`` (s) and ``integrator`` go to ``<option>``.

    MuJoCo needs each rotational inertia to satisfy the triangle inequality, as a physical one
    does; a point payload (zero inertia) is given none.
    """
    b, ch = robot.body, robot.chain
    sites = "".join(
        f'<site name="rotor{k}" pos="{_v(p)}"/>' for k, p in enumerate(np.asarray(rotors.positions))
    )
    spin = np.asarray(rotors.spin, dtype=float) * float(rotors.yaw_coefficient)
    acts = "".join(
        f'<general name="thrust{k}" site="rotor{k}" gear="0 0 1 0 0 {float(s)!r}"/>'
        for k, s in enumerate(spin)
    )
    motors = "".join(f'<motor name="tau{i + 1}" joint="q{i + 1}"/>' for i in range(ch.n))
    inner = _chain(ch)
    g = float(robot.g)
    return (
        f'<mujoco model="ara-jax free flyer"><option timestep="{timestep!r}" '
        f'integrator="{integrator}" gravity="0 0 {-g!r}"><flag contact="disable"/></option>'
        f'<worldbody><body name="base"><freejoint name="base"/>'
        f"{_inertial(b.mass, b.com, b.inertia)}{sites}{inner}</body></worldbody>"
        f"<actuator>{acts}{motors}</actuator></mujoco>"
    )


def _chain(ch: Chain, joint_attrs=None) -> str:
    """The arm's bodies, the first mounted at ``ch.mount`` with ``R_B0 = Rx(+90 deg)`` (each
    joint's z is the body's -y), the payload welded to the last link's end. ``joint_attrs``:
    extra attributes of each hinge (a string a joint), e.g. its friction."""
    half = float(np.sqrt(0.5))  # R_B0 = Rx(+90 deg)
    inner = ""
    pm = float(ch.payload_mass)
    PI = np.asarray(ch.payload_inertia, dtype=float)
    if pm > 0:
        payload = (
            _inertial(pm, np.zeros(3), PI)
            if np.any(PI)
            else (f'<inertial pos="0 0 0" mass="{pm!r}" diaginertia="0 0 0"/>')
        )
        inner = f'<body name="payload" pos="{_v([ch.l[ch.n - 1], 0, 0])}">{payload}</body>'
    for i in reversed(range(ch.n)):
        pos = ch.mount if i == 0 else [ch.l[i - 1], 0, 0]
        quat = f' quat="{half!r} {half!r} 0 0"' if i == 0 else ""
        extra = "" if joint_attrs is None else f" {joint_attrs[i]}"
        inner = (
            f'<body name="link{i + 1}" pos="{_v(pos)}"{quat}>'
            f'<joint name="q{i + 1}" type="hinge" axis="0 0 1"{extra}/>'
            f"{_inertial(ch.m[i], [ch.lc[i], 0, 0], ch.inertia[i])}{inner}</body>"
        )
    return inner


def arm_mjcf(
    chain: Chain,
    g: float,
    coulomb=(0.0, 0.0),
    viscous=(0.0, 0.0),
    timestep: float = 1e-4,
    integrator: str = "Euler",
) -> str:
    """MJCF text of the arm on a fixed, level base (the world): its links as :func:`to_mjcf`
    writes them, each joint's Coulomb friction (N m) as MuJoCo's ``frictionloss`` (its own dry
    friction, a soft constraint) and its viscous friction (N m s/rad) as ``damping``; one
    ``motor`` a joint (N m). ``g`` m/s^2 along the world's -z (the arm's -y0)."""
    attrs = [
        f'frictionloss="{float(c)!r}" damping="{float(b)!r}"' for c, b in zip(coulomb, viscous)
    ]
    motors = "".join(f'<motor name="tau{i + 1}" joint="q{i + 1}"/>' for i in range(chain.n))
    return (
        f'<mujoco model="ara-jax arm"><option timestep="{timestep!r}" '
        f'integrator="{integrator}" gravity="0 0 {-float(g)!r}"><flag contact="disable"/>'
        f"</option><worldbody>{_chain(chain, attrs)}</worldbody>"
        f"<actuator>{motors}</actuator></mujoco>"
    )
