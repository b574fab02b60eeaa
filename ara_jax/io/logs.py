"""Logged runs of a real arm: read from CSV, ROS 2 bags and PX4 ULog, and resampled onto one
uniform grid (what ``ara-jax identify`` fits; docs/identify.md).

Signals are named as trajectory.csv names them: ``q_1, q_2`` rad, ``dq_1, dq_2`` rad/s,
``tau_1, tau_2`` N m, a free base's ``base_x, base_y, base_z`` m and ``base_phi, base_theta,
base_psi`` rad. Each signal keeps its own sample times (a different rate per signal, irregular
times and gaps are allowed); :func:`resample` puts the chosen ones on the fit's grid.

The readers of ROS 2 bags (``rosbags``) and ULog (``pyulog``) are an optional extra
(``pip install ara-jax[logs]``), imported only when such a log is read. Every problem is one
:class:`LogError` line naming the file and the signal (or topic).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .._errors import AraError

__all__ = [
    "LogError",
    "Signal",
    "read_log",
    "read_csv_log",
    "read_rosbag",
    "read_ulog",
    "resample",
    "JOINT_SIGNALS",
]

#: The arm's signals, in the order the fit stacks them.
JOINT_SIGNALS = ("q_1", "q_2", "dq_1", "dq_2", "tau_1", "tau_2")


class LogError(AraError, ValueError):
    """A log that cannot be used; the message names the file and the signal or topic."""


class Signal(NamedTuple):
    """One logged signal: ``t`` (n,) s, strictly increasing; ``x`` (n,) in its unit."""

    t: np.ndarray
    x: np.ndarray


def _checked(path, name: str, t, x) -> Signal:
    t, x = np.asarray(t, np.float64), np.asarray(x, np.float64)
    if len(t) < 2:
        raise LogError(f"{path}: {name}: expected at least 2 samples, got {len(t)}")
    if not np.all(np.isfinite(t)):
        raise LogError(
            f"{path}: {name}: the time is not finite at sample {_first(~np.isfinite(t))}"
        )
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise LogError(
            f"{path}: {name}: expected increasing time, got t = {t[i]:g} s after {t[i - 1]:g} s "
            f"(sample {i + 1})"
        )
    if not np.all(np.isfinite(x)):
        i = _first(~np.isfinite(x))
        raise LogError(f"{path}: {name}: expected finite values, got {x[i]} at t = {t[i]:g} s")
    return Signal(t, x)


def _first(mask) -> int:
    return int(np.flatnonzero(mask)[0])


def read_csv_log(path: str | Path) -> dict[str, Signal]:
    """A CSV log: a header of column names, one of them ``t`` (s); every other column a signal.
    An empty cell is a sample not taken (so one file can hold signals of different rates);
    ``nan`` or ``inf`` is a bad value."""
    path = Path(path)
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise LogError(f"{path}: cannot read ({e.strerror or type(e).__name__})") from None
    except UnicodeDecodeError:
        raise LogError(f"{path}: not a text file") from None
    if not rows:
        raise LogError(f"{path}: empty (expected a header with a column t)")
    header = [h.strip() for h in rows[0]]
    if "t" not in header:
        raise LogError(f"{path}: expected a column t (s), got columns {', '.join(header)}")
    cols: dict[str, list[tuple[float, float]]] = {h: [] for h in header if h != "t"}
    it = header.index("t")
    for n, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(header):
            raise LogError(f"{path}: line {n}: expected {len(header)} cells, got {len(row)}")
        try:
            t = float(row[it])
        except ValueError:
            raise LogError(f"{path}: line {n}: t: expected a number, got {row[it]!r}") from None
        for h, cell in zip(header, row):
            if h == "t" or not cell.strip():
                continue
            try:
                cols[h].append((t, float(cell)))
            except ValueError:
                raise LogError(f"{path}: line {n}: {h}: expected a number, got {cell!r}") from None
    out = {}
    for h, pairs in cols.items():
        if pairs:
            arr = np.asarray(pairs)
            out[h] = _checked(path, h, arr[:, 0], arr[:, 1])
    return out


def _need(module: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise LogError(
            f"reading this log needs {module.split('.')[0]}: pip install 'ara-jax[logs]'"
        ) from None


def read_rosbag(
    path: str | Path, topic: str = "/joint_states", joints: tuple[str, ...] | None = None
) -> dict[str, Signal]:
    """A ROS 2 bag (a folder with metadata.yaml, or its .db3 / .mcap file), read with
    ``rosbags``: ``sensor_msgs/msg/JointState`` on ``topic``; ``joints`` the two joints' names
    (default: the first two of the first message). Position, velocity and effort become
    ``q_i``, ``dq_i``, ``tau_i`` (an empty field: not logged); the time is the header's stamp
    (the bag's receive time where the stamp is zero), from the first message."""
    rosbag2 = _need("rosbags.rosbag2")
    typesys = _need("rosbags.typesys")
    path = Path(path)
    folder = path.parent if path.is_file() else path
    store = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)
    try:
        reader = rosbag2.Reader(folder)
        reader.open()
    except Exception as e:  # rosbags raises its own errors for a bag it cannot read
        raise LogError(f"{path}: not a readable ROS 2 bag ({e})") from None
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            topics = sorted({c.topic for c in reader.connections})
            raise LogError(f"{path}: no topic {topic} (--topic; the bag has {', '.join(topics)})")
        if conns[0].msgtype != "sensor_msgs/msg/JointState":
            raise LogError(
                f"{path}: {topic}: expected sensor_msgs/msg/JointState, got {conns[0].msgtype}"
            )
        t, fields = [], {"q": [], "dq": [], "tau": []}
        names = joints
        for conn, stamp, raw in reader.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if names is None:
                names = tuple(msg.name[:2])
            idx = []
            for j in names:
                if j not in list(msg.name):
                    raise LogError(f"{path}: {topic}: no joint {j!r} (joints {list(msg.name)})")
                idx.append(list(msg.name).index(j))
            ns = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
            t.append(ns if ns > 0 else int(stamp))  # integer ns: no rounding of epoch seconds
            for key, arr in (("q", msg.position), ("dq", msg.velocity), ("tau", msg.effort)):
                arr = np.asarray(arr, np.float64)
                fields[key].append([arr[i] for i in idx] if arr.size else [np.nan, np.nan])
    finally:
        reader.close()
    t = np.asarray([k - t[0] for k in t], np.float64) * 1e-9
    out = {}
    for key, vals in fields.items():
        v = np.asarray(vals)
        for i in range(2):
            if np.all(np.isnan(v[:, i])):
                continue  # the field was empty: not logged
            out[f"{key}_{i + 1}"] = _checked(f"{path} ({topic})", f"{key}_{i + 1}", t, v[:, i])
    return out


def read_ulog(path: str | Path) -> dict[str, Signal]:
    """A PX4 ULog, read with ``pyulog``: the body's position (``vehicle_local_position``: x, y,
    z, north-east-down, as ``base_x``, ``base_y`` east and ``base_z`` up, m, ENU as the package's
    earth frame) and attitude (``vehicle_attitude``'s quaternion as ZYX Euler angles
    ``base_phi, base_theta, base_psi``, rad, in the same frame), the time from the log's
    first sample."""
    ulog_mod = _need("pyulog")
    path = Path(path)
    try:
        ulog = ulog_mod.ULog(str(path), ["vehicle_local_position", "vehicle_attitude"])
    except Exception as e:  # pyulog raises its own errors for a file it cannot parse
        raise LogError(f"{path}: not a readable ULog ({e})") from None
    data = {d.name: d.data for d in ulog.data_list}
    out = {}
    t_start = ulog.start_timestamp
    if "vehicle_local_position" in data:
        d = data["vehicle_local_position"]
        t = (d["timestamp"] - t_start) * 1e-6
        for name, x in (("base_x", d["y"]), ("base_y", d["x"]), ("base_z", -d["z"])):
            out[name] = _checked(path, name, t, x)  # NED -> ENU
    if "vehicle_attitude" in data:
        d = data["vehicle_attitude"]
        t = (d["timestamp"] - t_start) * 1e-6
        w, x, y, z = (np.asarray(d[f"q[{i}]"], np.float64) for i in range(4))
        R = _rotation(w, x, y, z)  # body FRD -> earth NED, (n, 3, 3)
        ned_enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        frd_flu = np.diag([1.0, -1.0, -1.0])
        R = ned_enu @ R @ frd_flu  # body FLU -> earth ENU
        phi = np.arctan2(R[:, 2, 1], R[:, 2, 2])
        theta = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
        psi = np.arctan2(R[:, 1, 0], R[:, 0, 0])
        for name, v in (("base_phi", phi), ("base_theta", theta), ("base_psi", psi)):
            out[name] = _checked(path, name, t, v)
    if not out:
        raise LogError(f"{path}: no vehicle_local_position or vehicle_attitude in the log")
    return out


def _rotation(w, x, y, z):
    """Rotation matrices (n, 3, 3) of unit quaternions ``w + x i + y j + z k`` (each (n,))."""
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def read_log(path: str | Path, topic: str = "/joint_states", joints=None) -> dict[str, Signal]:
    """Any log by its kind: ``.csv``; ``.ulg`` (PX4); a ROS 2 bag (a folder with
    metadata.yaml, or a ``.db3`` / ``.mcap`` file)."""
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file or folder")
    if path.is_dir() or path.suffix in (".db3", ".mcap"):
        return read_rosbag(path, topic, joints)
    if path.suffix == ".ulg":
        return read_ulog(path)
    if path.suffix == ".csv":
        return read_csv_log(path)
    raise LogError(f"{path}: expected a .csv, a .ulg or a ROS 2 bag (a folder or .db3 / .mcap)")


def resample(
    signals: dict[str, Signal],
    names: tuple[str, ...],
    rate_hz: float,
    hold: tuple[str, ...] = (),
    max_gap: float = 2.5,
    source: str = "log",
):
    """The signals ``names`` on one uniform grid at ``rate_hz`` over the span they share:
    ``(t (n,), x (n, len(names)), mask (n,))``. Linear interpolation, but the signals in
    ``hold`` (a held command: the torque) take the last sample at or before each grid point.
    ``mask`` is 0 inside a gap of any signal (samples ``max_gap`` times its usual interval
    apart), else 1. A missing signal is a LogError naming it."""
    missing = [n for n in names if n not in signals]
    if missing:
        have = ", ".join(sorted(signals)) or "none"
        raise LogError(f"{source}: no signal {missing[0]} (it has {have})")
    t0 = max(signals[n].t[0] for n in names)
    t1 = min(signals[n].t[-1] for n in names)
    h = 1.0 / rate_hz
    if t1 <= t0:
        raise LogError(f"{source}: the signals {', '.join(names)} share no time span")
    grid = t0 + h * np.arange(int(np.floor((t1 - t0) / h + 1e-9)) + 1)
    cols, mask = [], np.ones(len(grid), bool)
    for n in names:
        s = signals[n]
        if n in hold:
            # A sample stamped up to a quarter interval late still belongs to its grid point.
            i = np.clip(np.searchsorted(s.t, grid + 0.25 * h, side="right") - 1, 0, len(s.t) - 1)
            cols.append(s.x[i])
        else:
            cols.append(np.interp(grid, s.t, s.x))
        # A gap: consecutive samples further apart than max_gap of the signal's usual
        # interval (or of the grid's, if coarser); grid points inside one are masked.
        usual = max(float(np.median(np.diff(s.t))), h)
        j = np.clip(np.searchsorted(s.t, grid, side="right"), 1, len(s.t) - 1)
        near = np.minimum(np.abs(grid - s.t[j - 1]), np.abs(s.t[j] - grid)) <= 0.5 * usual
        mask &= ((s.t[j] - s.t[j - 1]) <= max_gap * usual) | near
    return grid, np.stack(cols, axis=1), mask.astype(np.float64)
