"""Logs of the arm that no code of ara-jax simulated: MuJoCo runs the model the package's own
MJCF writer describes (``ara_jax.model.mjcf.arm_mjcf``: the arm on a fixed base, its friction
as MuJoCo's ``frictionloss`` and ``damping``), at its own integrator and step, under a PD loop
about a slow multisine with a multisine torque on top, commanded at the log's rate and held
(a digital controller); the encoders add white noise. What identification is checked against
(tests/test_identify.py, experiments/identify_study.py).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

#: The true plant of the checks: Table 2's arm (1 kg bars of 1 m), a payload, friction.
TRUE = {
    "plant.preset": "table2",
    "plant.model": "physical",
    "plant.payload_mass": 0.5,
    "plant.m": [1.0, 1.2],
    "disturbance.coulomb": [2.0, 1.0],
    "disturbance.viscous": [0.5, 0.3],
}


def overrides(values: dict) -> list[str]:
    """``--set`` strings of ``values`` (key -> TOML value)."""
    out = []
    for k, v in values.items():
        out.append(f"{k}={v!r}" if not isinstance(v, str) else f'{k}="{v}"')
    return [o.replace("'", '"') for o in out]


def arm_log(
    seed: int = 0,
    truth: dict | None = None,
    t_final: float = 10.0,
    rate_hz: float = 1000.0,
    mj_dt: float = 1e-4,
    integrator: str = "Euler",
    q_noise: float = 1e-4,
    dq_noise: float = 1e-3,
    friction: str = "mujoco",
) -> dict[str, np.ndarray]:
    """One logged run: ``t`` (n,) s and ``q_1, q_2`` rad (noisy encoders), ``dq_1, dq_2``
    rad/s (noisy), ``tau_1, tau_2`` N m (the command held over each log interval).

    The reference and the excitation differ by seed (phases and amplitudes drawn), the plant is
    ``TRUE`` with ``truth``'s changes."""
    import mujoco

    from ara_jax.config import build_scenario, load_config
    from ara_jax.model.mjcf import arm_mjcf
    from ara_jax.sim.free_flight import arm_chain

    values = {**TRUE, **(truth or {})}
    cfg = load_config(None, overrides(values))
    sc = build_scenario(cfg, np.float64)
    arm = sc.plant
    xml = arm_mjcf(
        arm_chain(arm),
        float(arm.g),
        coulomb=values["disturbance.coulomb"] if friction == "mujoco" else (0.0, 0.0),
        viscous=values["disturbance.viscous"] if friction == "mujoco" else (0.0, 0.0),
        timestep=mj_dt,
        integrator=integrator,
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    sub = int(round(1.0 / (rate_hz * mj_dt)))
    n = int(round(t_final * rate_hz))
    # The reference: a slow multisine about a raised pose; the excitation: a faster one.
    f_ref = np.array([0.13, 0.31, 0.53])
    a_ref = rng.uniform(0.3, 0.6, (2, 3))
    ph_ref = rng.uniform(0, 2 * np.pi, (2, 3))
    f_tau = np.array([0.7, 1.3, 2.9, 4.1])
    a_tau = rng.uniform(1.0, 3.0, (2, 4))
    ph_tau = rng.uniform(0, 2 * np.pi, (2, 4))
    q_mid = np.array([0.6, 0.4])
    c_true = np.asarray(values["disturbance.coulomb"], float)
    b_true = np.asarray(values["disturbance.viscous"], float)
    kp, kd = np.array([120.0, 60.0]), np.array([25.0, 12.0])

    def ref(t):
        s = np.sin(2 * np.pi * f_ref * t + ph_ref)
        c = np.cos(2 * np.pi * f_ref * t + ph_ref) * 2 * np.pi * f_ref
        return q_mid + (a_ref * s).sum(1), (a_ref * c).sum(1)

    data.qpos[:] = ref(0.0)[0]
    data.qvel[:] = ref(0.0)[1]
    mujoco.mj_forward(model, data)
    out = {k: np.empty(n) for k in ("t", "q_1", "q_2", "dq_1", "dq_2", "tau_1", "tau_2")}
    for k in range(n):
        t = k / rate_hz
        q = data.qpos.copy() + rng.normal(0.0, q_noise, 2)
        dq = data.qvel.copy() + rng.normal(0.0, dq_noise, 2)
        qr, dqr = ref(t)
        tau = (
            kp * (qr - q)
            + kd * (dqr - dq)
            + (a_tau * np.sin(2 * np.pi * f_tau * t + ph_tau)).sum(1)
        )
        out["t"][k] = t
        for i in range(2):
            out[f"q_{i + 1}"][k] = q[i]
            out[f"dq_{i + 1}"][k] = dq[i]
            out[f"tau_{i + 1}"][k] = tau[i]
        data.ctrl[:] = tau
        for _ in range(sub):
            if friction != "mujoco":  # the friction law itself, applied at every step
                v = data.qvel
                data.qfrc_applied[:] = -(c_true * np.sign(v) + b_true * v)
            mujoco.mj_step(model, data)
    return out


def write_csv(log: dict[str, np.ndarray], path: Path, columns=None) -> Path:
    """``log`` as a CSV file (a header of column names), the columns given or all."""
    cols = list(columns or log)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in zip(*(log[c] for c in cols)):
            w.writerow([repr(float(x)) for x in row])
    return path


def write_rosbag(log: dict[str, np.ndarray], path: Path, topic: str = "/joint_states") -> Path:
    """``log`` as a ROS 2 bag (rosbags' writer): ``sensor_msgs/msg/JointState`` on ``topic``,
    joints ``joint1, joint2``, position, velocity and effort, stamped at each sample."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    JointState = store.types["sensor_msgs/msg/JointState"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=8) as writer:
        conn = writer.add_connection(topic, JointState.__msgtype__, typestore=store)
        for k, t in enumerate(log["t"]):
            ns = int(round(float(t) * 1e9)) + 1_700_000_000 * 10**9
            msg = JointState(
                header=Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=""),
                name=["joint1", "joint2"],
                position=np.array([log["q_1"][k], log["q_2"][k]]),
                velocity=np.array([log["dq_1"][k], log["dq_2"][k]]),
                effort=np.array([log["tau_1"][k], log["tau_2"][k]]),
            )
            writer.write(conn, ns, store.serialize_cdr(msg, JointState.__msgtype__))
    return path


def write_ulog(path: Path, t, position_ned, quat_ned) -> Path:
    """A minimal PX4 ULog (format version 1): ``vehicle_local_position`` (x, y, z, m, NED)
    and ``vehicle_attitude`` (q, body FRD to earth NED, w first) at the times ``t`` (s), written
    byte by byte as the format's specification lays it out (pyulog has no writer)."""
    import struct

    def msg(kind: bytes, payload: bytes) -> bytes:
        return struct.pack("<HB", len(payload), kind[0]) + payload

    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    out += msg(b"B", bytes(8) + bytes(8) + bytes(24))  # flag bits: no incompatible flags
    out += msg(b"F", b"vehicle_local_position:uint64_t timestamp;float x;float y;float z;")
    out += msg(b"F", b"vehicle_attitude:uint64_t timestamp;float[4] q;")
    out += msg(b"A", struct.pack("<BH", 0, 0) + b"vehicle_local_position")
    out += msg(b"A", struct.pack("<BH", 0, 1) + b"vehicle_attitude")
    for k, tk in enumerate(t):
        us = int(round(float(tk) * 1e6))
        out += msg(b"D", struct.pack("<HQ3f", 0, us, *map(float, position_ned[k])))
        out += msg(b"D", struct.pack("<HQ4f", 1, us, *map(float, quat_ned[k])))
    Path(path).write_bytes(bytes(out))
    return Path(path)


if __name__ == "__main__":  # the tour's log: python tests/mujoco_logs.py OUT.csv [SECONDS]
    import sys

    seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 2.0
    log = arm_log(seed=7, t_final=seconds, friction="applied")
    with open(sys.argv[1], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(list(log))
        for row in zip(*log.values()):
            w.writerow([f"{float(x):.9g}" for x in row])
