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
        ax[j, 0].set_ylabel(f"e, joint {j + 1} (rad)")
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
