"""Figures: the paper's Figs. 5-10 equivalents and comparisons. Inputs are trajectory dicts of
NumPy arrays with keys t, q, dq, qd, dqd, tau (n, 2) and diagnostics (n, 7)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = [
    "plot_states",
    "plot_positions",
    "plot_speeds",
    "plot_torques",
    "plot_estimates",
    "plot_errors",
    "plot_lyapunov",
    "plot_free_base",
    "plot_side_view",
    "animate_side_view",
]


def _axes(nrows, ncols, title, size=(10, 6)):
    fig, ax = plt.subplots(nrows, ncols, figsize=size, squeeze=False, sharex=True)
    fig.suptitle(title)
    return fig, ax


def plot_states(traj, title="Joint states", settle_time=None):
    """Position and speed of each joint against the reference (Figs. 5-6)."""
    fig, ax = _axes(2, 2, title)
    t = traj["t"]
    for j in range(2):
        ax[0, j].plot(t, traj["qd"][:, j], "k--", lw=1.2, label="desired")
        ax[0, j].plot(t, traj["q"][:, j], lw=1.2, label="actual")
        ax[0, j].set_title(f"joint {j + 1}")
        ax[0, j].set_ylabel("angle (rad)")
        ax[1, j].plot(t, traj["dqd"][:, j], "k--", lw=1.2, label="desired")
        ax[1, j].plot(t, traj["dq"][:, j], lw=1.0, label="actual")
        ax[1, j].set_ylabel("speed (rad/s)")
        ax[1, j].set_xlabel("t (s)")
        for a in ax[:, j]:
            a.grid(alpha=0.3)
            if settle_time:
                a.axvline(settle_time, color="0.6", lw=0.8, ls=":")
    ax[0, 0].legend(loc="upper right")
    return fig


def _per_joint(traj, key, ref_key, ylabel, title):
    fig, ax = _axes(2, 1, title, size=(9, 6))
    t = traj["t"]
    for j in range(2):
        a = ax[j, 0]
        if ref_key:
            a.plot(t, traj[ref_key][:, j], "k--", lw=1.2, label="desired")
        a.plot(t, traj[key][:, j], lw=1.0, label="actual" if ref_key else f"joint {j + 1}")
        a.set_ylabel(f"{ylabel}, joint {j + 1}")
        a.grid(alpha=0.3)
    ax[-1, 0].set_xlabel("t (s)")
    ax[0, 0].legend(loc="upper right")
    return fig


def plot_positions(traj, title="Position of joints 1 and 2"):
    """Fig. 7."""
    return _per_joint(traj, "q", "qd", "angle (rad)", title)


def plot_speeds(traj, title="Speed of joints 1 and 2"):
    """Fig. 8."""
    return _per_joint(traj, "dq", "dqd", "speed (rad/s)", title)


def plot_torques(traj, title="Control inputs"):
    """Fig. 9."""
    return _per_joint(traj, "tau", None, "torque (N m)", title)


ADAPTIVE_NOTE = (
    "The adaptation only has to drive the tracking error to zero;\nthe estimates need not "
    "converge to the true terms (Fig. 10 of the paper shows the same)."
)
MODEL_NOTE = (
    "The estimates are the controller's calculated model at the measured state: fixed, never "
    "adapted\n(controller.model_scale x the plant without its payload, or [controller.model])."
)


def plot_estimates(traj, title="Estimated dynamic terms against the true ones", note=ADAPTIVE_NOTE):
    """Fig. 10: Frobenius norms of M_hat, C_hat, G_hat beside those of M, C, G; ``note`` says
    what the estimates are (adapted weights, :data:`ADAPTIVE_NOTE`, or a fixed model,
    :data:`MODEL_NOTE`)."""
    d = traj["diagnostics"]
    fig, ax = _axes(3, 1, title, size=(9, 7.5))
    t = traj["t"]
    units = {"M": "kg m^2", "C": "kg m^2/s", "G": "N m"}
    for i, (name, est, true) in enumerate((("M", 1, 2), ("C", 3, 4), ("G", 5, 6))):
        ax[i, 0].plot(t, d[:, true], "k--", lw=1.2, label=f"|{name}| (true plant)")
        ax[i, 0].plot(t, d[:, est], lw=1.0, label=f"|{name}_hat| (controller's estimate)")
        ax[i, 0].set_ylabel(f"|{name}| ({units[name]})")
        ax[i, 0].grid(alpha=0.3)
        # Beside the axes, so that the legend never hides a curve.
        ax[i, 0].legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8)
    ax[-1, 0].set_xlabel("t (s)")
    fig.text(
        0.01,
        -0.02,
        "|A|: Frobenius norm, sqrt(sum of squared elements), at each instant. " + note,
        fontsize=8,
        color="0.3",
        ha="left",
        va="top",
    )
    return fig


def plot_errors(trajs: dict, title="Tracking error", settle_time=None):
    """Error ``q_d - q`` per joint for several labelled runs (one line each)."""
    fig, ax = _axes(2, 1, title, size=(9, 6))
    for label, tr in trajs.items():
        e = tr["qd"] - tr["q"]
        for j in range(2):
            ax[j, 0].plot(tr["t"], e[:, j], lw=1.0, label=label)
    for j in range(2):
        ax[j, 0].set_ylabel(f"e = q_d - q, joint {j + 1} (rad)")
        ax[j, 0].grid(alpha=0.3)
        if settle_time:
            ax[j, 0].axvline(
                settle_time,
                color="0.6",
                lw=0.8,
                ls=":",
                label=f"settle time ({settle_time:g} s)" if j == 0 else None,
            )
    ax[-1, 0].set_xlabel("t (s)")
    # Beside the axes, so that the legend never hides a curve.
    ax[0, 0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return fig


def plot_lyapunov(traj, title="Lyapunov function (computable part, Eq. 48)"):
    fig, ax = plt.subplots(figsize=(9, 3.5))
    v = np.maximum(traj["diagnostics"][:, 0], 1e-16)
    ax.semilogy(traj["t"], v)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("V")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return fig


# --------------------------------------------------------------------------- a free base
def _tilt(quat):
    """The angle between body z and earth z (rad) of quaternions (T, 4) [w, x, y, z]."""
    x, y = quat[:, 1], quat[:, 2]
    return np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))


def plot_free_base(traj, set_point, title="The body", settle_time=None):
    """A free base against time: the body origin's error from ``set_point`` (3,) m per earth
    axis, its tilt (rad), and each rotor's thrust with its limit (N)."""
    fig, ax = _axes(3, 1, title, size=(9, 8))
    t = traj["t"]
    e = traj["base_p"] - np.asarray(set_point)[None]
    for i, name in enumerate("xyz"):
        ax[0, 0].plot(t, e[:, i], lw=1.0, label=name)
    ax[0, 0].set_ylabel("position error (m)")
    ax[0, 0].legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8)
    ax[1, 0].plot(t, _tilt(traj["base_quat"]), lw=1.0)
    ax[1, 0].set_ylabel("tilt (rad)")
    thrust = traj["thrust"]
    # Rotors whose thrusts coincide (a symmetric layout's mirror pairs) are one line, named
    # together, instead of one drawn over the other.
    groups: list[list[int]] = []
    for k in range(thrust.shape[1]):
        same = next((g for g in groups if np.allclose(thrust[:, g[0]], thrust[:, k],
                                                       rtol=1e-6, atol=1e-9)), None)  # fmt: skip
        if same is None:
            groups.append([k])
        else:
            same.append(k)
    for g in groups:
        name = "rotor" + ("s " if len(g) > 1 else " ") + " and ".join(str(k + 1) for k in g)
        ax[2, 0].plot(t, thrust[:, g[0]], lw=0.9, label=name)
    limits = np.unique(np.asarray(traj["thrust_max"]))
    for i, lim in enumerate(limits):
        ax[2, 0].axhline(lim, color="k", ls="--", lw=0.8,
                         label="thrust limit" if i == 0 else None)  # fmt: skip
    ax[2, 0].set_ylabel("thrust (N)")
    ax[2, 0].legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=7, ncol=1)
    ax[-1, 0].set_xlabel("t (s)")
    for i, a in enumerate(ax[:, 0]):
        a.grid(alpha=0.3)
        if settle_time:
            a.axvline(settle_time, color="0.6", lw=0.8, ls=":",
                      label=f"settle time ({settle_time:g} s)" if i == 1 else None)  # fmt: skip
    if settle_time:
        ax[1, 0].legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8)
    return fig


#: The robot's four polylines in the side view: body (the rotors' span through its origin),
#: mount (origin to joint 1), arm (joints and links), end effector; ``(format, style)`` each.
_ROBOT_STYLE = (
    ("-", dict(lw=3, color="0.25", solid_capstyle="round")),
    ("-", dict(lw=1.5, color="0.4")),
    ("o-", dict(lw=2, ms=3, color="C0")),
    ("s", dict(ms=6, color="C3")),
)


def _robot_lines(traj, i):
    """The robot at sample ``i`` in the x-z plane: ``(x, z)`` of each of :data:`_ROBOT_STYLE`'s
    polylines."""
    rot = traj["rotor_points"][i]
    arm = traj["arm_points"][i]
    p = traj["base_p"][i]
    lo, hi = np.argmin(rot[:, 0]), np.argmax(rot[:, 0])
    return (
        ([rot[lo, 0], p[0], rot[hi, 0]], [rot[lo, 2], p[2], rot[hi, 2]]),
        ([p[0], arm[0, 0]], [p[2], arm[0, 2]]),
        (arm[:, 0], arm[:, 2]),
        ([arm[-1, 0]], [arm[-1, 2]]),
    )


def _draw_robot(a, traj, i, alpha=1.0, label=None):
    """The robot at sample ``i`` in the x-z plane: the rotors' span, the arm, the payload."""
    drawn = [
        a.plot(x, z, fmt, alpha=alpha, **style)[0]
        for (x, z), (fmt, style) in zip(_robot_lines(traj, i), _ROBOT_STYLE)
    ]
    if label is not None:
        drawn[0].set_label(label)
    return drawn[:1]


def _side_limits(traj):
    pts = np.concatenate([traj["rotor_points"], traj["arm_points"]], axis=1)
    lo, hi = pts.min(axis=(0, 1)), pts.max(axis=(0, 1))
    pad = 0.1 * max(hi[0] - lo[0], hi[2] - lo[2], 0.5)
    return (lo[0] - pad, hi[0] + pad), (lo[2] - pad, hi[2] + pad)


def plot_side_view(traj, title="Side view", instants=5):
    """The robot (body and rotors' span, arm, payload as a square) seen along earth y, drawn at
    ``instants`` times from start to end (later ones darker); axes in m, equal scale."""
    fig, a = plt.subplots(figsize=(11, 6), layout="constrained")
    n = len(traj["t"])
    picks = np.unique(np.linspace(0, n - 1, instants).round().astype(int))
    for j, i in enumerate(picks):
        alpha = 0.25 + 0.75 * (j + 1) / len(picks)
        _draw_robot(a, traj, i, alpha)
        arm = traj["arm_points"][i]
        a.annotate(f"{traj['t'][i]:.2g} s", (arm[-1, 0], arm[-1, 2]), fontsize=7,
                   xytext=(4, -8), textcoords="offset points", alpha=alpha)  # fmt: skip
    xl, zl = _side_limits(traj)
    a.set_xlim(*xl)
    a.set_ylim(*zl)
    a.set_aspect("equal")
    a.set_xlabel("x (m, earth)")
    a.set_ylabel("z (m, earth)")
    a.set_title(title)
    a.grid(alpha=0.3)
    _side_legend(a, len(picks))
    return fig


def _side_legend(a, instants: int) -> None:
    """What the side view's marks are (one entry each, drawn as they are drawn)."""
    from matplotlib.lines import Line2D

    marks = [
        Line2D([], [], color="0.25", lw=3, label="body: the rotors' span and its origin"),
        Line2D([], [], color="0.4", lw=1.5, label="mount: body origin to joint 1"),
        Line2D([], [], color="C0", lw=2, marker="o", ms=3, label="arm: joints and links"),
        Line2D([], [], color="C3", ls="", marker="s", ms=6, label="end effector (payload)"),
    ]
    a.legend(handles=marks, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
             title=f"{instants} instants, the time beside each; later darker",
             title_fontsize=8)  # fmt: skip


def animate_side_view(traj, title="Side view", fps: int = 20, frames: int = 100) -> bytes:
    """The side view as a GIF (its bytes): at most ``frames`` frames spread over the run,
    ``fps`` per second (Pillow, matplotlib's own dependency).

    The axes, their ticks, labels and grid are drawn once; each frame restores that picture and
    draws the robot's four lines and the title over it (matplotlib's blitting). Drawn whole
    for every frame, twice (FuncAnimation's draw, then the writer's savefig, after clearing the
    axes), the GIF of a 3 s run took 55 s of a 85 s ``simulate --animate``."""
    import io

    from PIL import Image

    fig, a = plt.subplots(figsize=(6, 4.5))
    n = len(traj["t"])
    picks = np.unique(np.linspace(0, n - 1, min(frames, n)).round().astype(int))
    xl, zl = _side_limits(traj)
    a.set_xlim(*xl)
    a.set_ylim(*zl)
    a.set_aspect("equal")
    a.set_xlabel("x (m, earth)")
    a.set_ylabel("z (m, earth)")
    a.grid(alpha=0.3)
    lines = [a.plot([], [], fmt, animated=True, **style)[0] for fmt, style in _ROBOT_STYLE]
    head = a.set_title(f"{title}  t = {traj['t'][picks[-1]]:.2f} s", animated=True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for i in picks:
        canvas.restore_region(background)
        for line, (x, z) in zip(lines, _robot_lines(traj, i)):
            line.set_data(x, z)
            a.draw_artist(line)
        head.set_text(f"{title}  t = {traj['t'][i]:.2f} s")
        a.draw_artist(head)
        w, h = canvas.get_width_height()
        images.append(Image.frombuffer("RGBA", (w, h), bytes(canvas.buffer_rgba()), "raw"))
    plt.close(fig)
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:],
                   duration=int(1000 / fps), loop=0)  # fmt: skip
    return buf.getvalue()
