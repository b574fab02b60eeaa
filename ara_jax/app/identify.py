"""``ara-jax identify CONFIG LOG... --params KEY,...``: the plant's parameters fitted to logged
runs (docs/identify.md), written as identified.toml, a config overlay every command reads with
``--overlay``."""

from __future__ import annotations

import dataclasses
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ConfigError
from .._x64 import ensure_x64
from ..config.build import params_from_config
from ..config.identify import fit_tree, identified_leaves, identify_params, overlay_text
from ..config.schema import cfg_kinds, key_unit
from ..io.files import atomic_write_text, prepare_out_dir, save_figure, write_csv, write_json
from ..io.logs import LogError, read_log, resample
from ..sim.params import build
from ..tune.identify import (
    Identification,
    blocks_at,
    covariance,
    cut_segments,
    friction_rate,
    solve,
    stable_substeps,
    whiteness,
)

__all__ = ["run_identify", "load_segments", "noise_std", "plot_fit"]


def _count(n: int, what: str) -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


def noise_std(q) -> np.ndarray:
    """Each column's white-noise level (rad) from its second differences, robustly: for white
    noise of std s they have std sqrt(6) s; a smooth motion's own second difference at a log's
    rate is far smaller. The median absolute deviation keeps an outlier from ruling it."""
    d2 = np.diff(np.asarray(q), 2, axis=0)
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    return np.maximum(1.4826 * mad / np.sqrt(6.0), 1e-12)


def _velocity(t, q, window: int = 5):
    """dq (n, 2) of q (n, 2) by a local straight-line fit over +-``window`` samples (where the
    log has no velocity: only the segments' starting guesses use it)."""
    n = len(t)
    out = np.empty_like(q)
    for i in range(n):
        lo, hi = max(0, i - window), min(n, i + window + 1)
        tt = t[lo:hi] - t[i]
        A = np.stack([np.ones_like(tt), tt], 1)
        out[i] = np.linalg.lstsq(A, q[lo:hi], rcond=None)[0][1]
    return out


def load_segments(paths, rate_hz, segment_s: float, topic):
    """Every log's signals on the fit's grid, cut into segments of ``segment_s`` s and batched
    together: ``(segments, grids, logs, dropped)``; ``grids``: per log ``(t, q, mask)`` for the
    figure and fit.csv; ``dropped``: segments left out (their start lies in a gap). The RK4
    substeps are the caller's to set (they depend on the plant)."""
    parts, grids, rates, dropped = [], [], [], 0
    for path in paths:
        sig = read_log(path, topic)
        for name in ("q_1", "q_2", "tau_1", "tau_2"):
            if name not in sig:
                have = ", ".join(sorted(sig)) or "none"
                raise LogError(
                    f"{path}: no signal {name} (identify drives the model with the logged "
                    f"torques tau_1, tau_2 and fits q_1, q_2; the log has {have})"
                )
        rate = rate_hz or 1.0 / float(np.median(np.diff(sig["q_1"].t)))
        rates.append(rate)
        has_dq = "dq_1" in sig and "dq_2" in sig
        names = ("q_1", "q_2", "tau_1", "tau_2") + (("dq_1", "dq_2") if has_dq else ())
        t, x, mask = resample(sig, names, rate, hold=("tau_1", "tau_2"), source=str(path))
        q, tau = x[:, 0:2], x[:, 2:4]
        dq = x[:, 4:6] if has_dq else _velocity(t, q)
        samples = int(round(segment_s * rate))
        if samples < 3:
            raise ConfigError(f"--segment: {segment_s:g} s is under 3 samples at {rate:g} Hz")
        if len(t) < samples:
            raise LogError(
                f"{path}: {t[-1] - t[0]:.3g} s of log is shorter than one segment "
                f"(--segment {segment_s:g} s)"
            )
        seg = cut_segments(t, q, dq, tau, mask, samples, dt=1.0 / rate)
        dropped += len(t) // samples - seg.n
        parts.append(seg)
        grids.append((t, q, mask))
    if len({round(r, 6) for r in rates}) > 1:
        raise LogError(
            f"the logs have different rates ({', '.join(f'{r:g}' for r in rates)} Hz): "
            "give one with --rate"
        )
    if sum(p.n for p in parts) == 0:
        raise LogError("no segment starts at a logged sample (every start lies in a gap)")
    seg = jax.tree_util.tree_map(lambda *a: jnp.asarray(np.concatenate(a, axis=0)), *parts)
    return seg, grids, parts, dropped


def plot_fit(grids, parts, sim_q, names):
    """Logged (dots) and simulated (lines, one a segment) joint angles of the first log, and
    the residual under each."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        2, 2, figsize=(11, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    t, q, _ = grids[0]
    seg = parts[0]
    L = seg.length
    n0 = len(seg.t0)
    for j in range(2):
        ax, axr = axes[0, j], axes[1, j]
        ax.plot(t, q[:, j], ".", ms=1.5, color="0.55", label="logged")
        for s in range(n0):
            ts = np.asarray(seg.t0[s]) + seg.dt * np.arange(L)
            ax.plot(
                ts, sim_q[s, :, j], "-", lw=1.0, color="C0", label="simulated" if s == 0 else None
            )
            axr.plot(
                ts, 1e3 * (sim_q[s, :, j] - np.asarray(seg.q[s, :, j])), "-", lw=0.6, color="C3"
            )
        ax.set_title(f"joint {j + 1}")
        ax.set_ylabel("q (rad)")
        axr.set_ylabel("sim - log (mrad)")
        axr.set_xlabel("t (s)")
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(
        f"identify: {_count(len(names), 'parameter')} fitted; logged angles (dots) and each "
        "segment simulated from its fitted start (lines)"
    )
    fig.tight_layout()
    return fig


def run_identify(args, progress=print) -> int:
    """The command: read, fit, report, write (identified.toml, identify.json, fit.csv,
    fit.png); nothing is written before the fit ends."""
    from ..config.load import load_config

    t_start = time.perf_counter()
    ensure_x64()
    cfg = load_config(args.config, args.set or (), None)
    prep = _prepare(args, cfg)
    problem, params, seg = prep.problem, prep.params, prep.seg
    progress(
        f"identify: {_count(len(params), 'parameter')} ({', '.join(p.name for p in params)}) "
        f"from {_count(len(args.logs), 'log')}: {seg.n} segments of {seg.length} samples at "
        f"{1 / seg.dt:g} Hz, {seg.substeps} RK4 steps a sample"
        + (f", {prep.dropped} left out in gaps" if prep.dropped else "")
    )
    out = prepare_out_dir(args.out, force=getattr(args, "force", False))
    t_fit = time.perf_counter()
    if prep.sign_note:
        progress(f"  {prep.sign_note}")
    fit = solve(
        problem,
        max_steps=args.max_steps,
        progress=lambda n, c: progress(f"  step {n}: cost {c:.6g}"),
    )
    fit_s = time.perf_counter() - t_fit
    est = _estimates(prep, fit, cfg)
    progress(f"fit: {fit.steps} steps in {fit_s:.1f} s" + ("" if fit.converged else " (max steps)"))
    _say_fit(progress, est, prep.sigma0)
    times = {"fit": fit_s, "total": time.perf_counter() - t_start}
    _write_identified(out, args, prep, fit, est, times)
    progress(f"wrote {out}/identified.toml, identify.json, fit.csv and fit.png")
    return 0


def _check_args(args) -> None:
    """The command's own options, each checked (a config error naming the option)."""
    if args.segment <= 0:
        raise ConfigError(f"--segment: expected a duration > 0 s, got {args.segment:g}")
    if args.rate is not None and not args.rate > 0:
        raise ConfigError(f"--rate: expected a rate > 0 Hz, got {args.rate:g}")
    if args.substeps is not None and args.substeps < 1:
        raise ConfigError(f"--substeps: expected an integer >= 1, got {args.substeps}")
    if not args.sign_width > 0:
        raise ConfigError(f"--sign-width: expected a width > 0 rad/s, got {args.sign_width:g}")


class _Prepared(NamedTuple):
    """What the fit starts from: the problem, its parameters, the config's tree (fit-ready), the
    segments cut from the logs (``grids``, ``parts``: the logs as read, for the figure),
    ``dropped`` the samples left out in gaps, ``sigma0`` the logs' noise per joint (rad), and
    the note on the friction sign (or None)."""

    problem: Any
    params: list
    tree: Any
    seg: Any
    grids: Any
    parts: list
    dropped: int
    sigma0: np.ndarray
    sign_note: str | None


def _prepare(args, cfg) -> _Prepared:
    """The identification problem of the logs under the config: the parameters named by
    ``--params``, the segments, RK4 steps enough for the friction's stiffness, and a refusal of
    a parameter the logged angles do not depend on."""
    keys = [k.strip() for group in args.params or [] for k in group.split(",") if k.strip()]
    tree = params_from_config(cfg)
    params = identify_params(keys, cfg, tree)
    _check_args(args)
    tree, sign_note = fit_tree(tree, args.sign_width)
    # Device arrays once: the fit's programs take the tree as an argument at every call.
    tree = jax.tree_util.tree_map(jnp.asarray, tree)
    seg, grids, parts, dropped = load_segments(args.logs, args.rate, args.segment, args.topic)
    # RK4 steps a log interval: as given, else enough to follow the friction's stiffness at the
    # logged poses (a smooth sign's slope at rest over the arm's inertia), with a quarter to
    # spare (a fit may raise the friction).
    rate = friction_rate(build(tree, jnp.float64), np.asarray(seg.q)[:, ::10].reshape(-1, 2))
    substeps = args.substeps or stable_substeps(1.25 * rate, seg.dt)
    seg = dataclasses.replace(seg, substeps=substeps)
    parts = [dataclasses.replace(p, substeps=substeps) for p in parts]
    sigma0 = noise_std(np.asarray(seg.q).reshape(-1, 2))
    problem = Identification(params, tree, seg, jnp.asarray(1.0 / sigma0))
    # A parameter the logged signals do not depend on cannot be identified: say which.
    r0, A, _ = blocks_at(problem, jnp.asarray(problem.theta0()), seg.x0)
    if not np.all(np.isfinite(np.asarray(r0))):
        raise ConfigError(
            f"--substeps: the model diverges from the logged starts at {substeps} RK4 steps "
            "an interval (a stiff friction sign: more --substeps, or a wider --sign-width)"
        )
    col = np.sqrt(np.sum(np.asarray(A) ** 2, axis=(0, 1)))
    flat = [p.name for p, c in zip(params, col) if not c > 1e-9 * max(col.max(), 1e-300)]
    if flat:
        raise ConfigError(
            [f"--params: {n}: cannot be identified from these logs (the simulated angles do not "
             "depend on it: its Jacobian column is zero)" for n in flat]
        )  # fmt: skip
    return _Prepared(problem, params, tree, seg, grids, parts, dropped, sigma0, sign_note)


class _Estimates(NamedTuple):
    """The fit read: ``rows`` a dict per parameter (name, unit, start, estimate, standard
    error), ``rms`` (2,) the residual's per joint (rad), ``corr`` the estimates' correlation,
    ``white`` the residual's whiteness per joint, ``res`` the residuals (segments, samples, 2),
    ``leaves`` the overlay's values by key."""

    rows: list
    rms: np.ndarray
    corr: np.ndarray
    white: list
    res: np.ndarray
    leaves: dict


def _estimates(prep: _Prepared, fit, cfg) -> _Estimates:
    """The estimates, their standard errors (the covariance scaled by the residual's rms,
    through the delta method where a parameter is fitted by its log) and the residual."""
    problem, params, seg = prep.problem, prep.params, prep.seg
    res = fit.residuals.reshape(seg.n, seg.length, 2) / np.asarray(problem.weights)
    mask = np.asarray(seg.mask)[..., None]
    rms = np.sqrt(np.sum((res * mask) ** 2, axis=(0, 1)) / np.sum(mask, axis=(0, 1)))
    cov, _ = covariance(problem, fit, jnp.asarray(1.0 / rms))
    values = problem.values(fit.theta)
    jac = np.array([v if p.log else 1.0 for p, v in zip(params, values)])
    cov_x = cov * np.outer(jac, jac)  # the delta method: d value / d theta
    se = np.sqrt(np.diag(cov_x))
    corr = cov_x / np.outer(se, se)
    kinds = cfg_kinds(cfg)
    rows = []
    for p, v, s, th0 in zip(params, values, se, problem.theta0()):
        unit = key_unit(".".join(p.accessor.path), kinds)
        start = float(np.exp(th0)) if p.log else float(th0)
        rows.append(
            {"name": p.name, "unit": unit, "start": start, "estimate": float(v),
             "std_error": float(s), "relative_std_error": float(s / abs(v)) if v else None}
        )  # fmt: skip
    leaves = identified_leaves(params, values, prep.tree)
    return _Estimates(rows, rms, corr, whiteness(res), res, leaves)


def _say_fit(progress, est: _Estimates, sigma0) -> None:
    """The fit's table on the terminal: each estimate, then the residual against the noise."""
    progress(f"  {'parameter':26s} {'start':>10s} {'estimate':>12s} {'std error':>10s}")
    for r in est.rows:
        progress(
            f"  {r['name']:26s} {r['start']:10.4g} {r['estimate']:12.6g} {r['std_error']:10.2g}"
            + (f" {r['unit']}" if r["unit"] else "")
        )
    white = est.white
    chi2_95 = {20: 31.41}.get(white[0]["lags"])
    progress(
        "  residual rms "
        + ", ".join(f"joint {j + 1} {est.rms[j]:.3g} rad" for j in range(2))
        + "; noise (log) "
        + ", ".join(f"{s:.3g}" for s in sigma0)
        + "; Ljung-Box Q(20) "
        + ", ".join(f"{w['ljung_box']:.1f}" for w in white)
        + (f" (white noise: below {chi2_95} at 95%)" if chi2_95 else "")
    )


def _write_identified(out, args, prep: _Prepared, fit, est: _Estimates, times: dict) -> None:
    """identified.toml, identify.json, fit.csv and fit.png, each written whole."""
    params, seg, res = prep.params, prep.seg, est.res
    sim_q = res + np.asarray(seg.q)  # simulated = residual + logged
    header = [
        f"ara-jax identify: {len(params)} parameters fitted to {', '.join(map(str, args.logs))}",
        f"config: {args.config or 'the defaults (section 7.2)'}; use it as an overlay: "
        "ara-jax simulate CONFIG --overlay identified.toml (also sweep, tune, envelope, export-c)",
        "each value: the estimate; the comment: its standard error (1 sigma)",
    ]
    notes = {}
    for p, r in zip(params, est.rows):
        key = ".".join(p.accessor.path)
        notes[key] = (notes.get(key, "") + "; " if key in notes else "") + (
            f"{r['name']} +- {r['std_error']:.3g}"
        )
    doc = {
        "config": args.config,
        "logs": [str(p) for p in args.logs],
        "params": est.rows,
        "correlation": est.corr.tolist(),
        "residual": {
            "rms": est.rms.tolist(),
            "unit": "rad",
            "noise_from_log": prep.sigma0.tolist(),
            "rho": [w["rho"].tolist() for w in est.white],
            "ljung_box": [w["ljung_box"] for w in est.white],
            "ljung_box_lags": est.white[0]["lags"],
        },
        "segments": {
            "count": seg.n,
            "samples": seg.length,
            "seconds": seg.length * seg.dt,
            "rate_hz": 1.0 / seg.dt,
            "dropped": prep.dropped,
            "substeps": seg.substeps,
        },
        "friction_sign": prep.sign_note or f"the config's ({prep.tree.disturbance.sign})",
        "solver": {
            "name": "Levenberg-Marquardt, the segments' starts eliminated (Schur complement)",
            "steps": fit.steps,
            "converged": fit.converged,
            "cost_start": fit.costs[0],
            "cost_end": fit.costs[-1],
        },
        "overlay": est.leaves,
        "time_s": times,
    }
    csv_rows = []
    t0s, qs, masks = np.asarray(seg.t0), np.asarray(seg.q), np.asarray(seg.mask)
    for s in range(seg.n):
        ts = t0s[s] + seg.dt * np.arange(seg.length)
        for k in range(seg.length):
            csv_rows.append([s, ts[k], *qs[s, k], *sim_q[s, k], *res[s, k], int(masks[s, k])])
    fig = plot_fit(prep.grids, prep.parts, sim_q, [p.name for p in params])
    write_csv(
        out / "fit.csv",
        ["segment", "t", "q_1", "q_2", "q_1_sim", "q_2_sim", "residual_1", "residual_2", "logged"],
        csv_rows,
    )
    save_figure(fig, out / "fit.png")
    write_json(out / "identify.json", doc)
    atomic_write_text(out / "identified.toml", overlay_text(est.leaves, header, notes))
