"""The files of one run: metrics.json, config.json, trajectory.csv and its figures (what
``ara-jax simulate`` writes)."""

from __future__ import annotations

from pathlib import Path

from .._version import __version__
from ..config.free import flies
from ..control.kinds import CONTROLLER_KINDS
from ..io.files import atomic_write_bytes, mark_out_dir, save_figure, write_csv, write_json
from ..sim.simulate import METRIC_NAMES
from .run import (
    FREE_RUN_METRIC_UNITS,
    RUN_METRIC_UNITS,
    RunResult,
    config_jsonable,
    trajectory_table,
)

__all__ = ["write_run"]


def write_run(
    out_dir: str | Path, cfg: dict, result: RunResult, title: str = "", animate: bool = False
) -> list[Path]:
    """Write metrics.json, trajectory.csv, config.json and the figures of one run; a free
    base's also base.png and side_view.png (and with ``animate`` side_view.gif)."""
    from . import figures as figs

    out_dir = mark_out_dir(out_dir)
    written = []
    meta = {
        "ara_jax_version": __version__,
        "controller": cfg["controller.kind"],
        "plant": cfg["plant.model"],
        "solver": cfg["sim.solver"],
        "precision": cfg["sim.precision"],
        "dt": cfg["sim.dt"],
        "t_final": cfg["sim.t_final"],
        "settle_time": cfg["sim.settle_time"],
        "wall_s": result.wall_s,
    }
    free = flies(cfg)
    meta["base"] = cfg["base.motion"]
    if free:
        meta["flight"] = cfg["flight.kind"]
        units = {k: FREE_RUN_METRIC_UNITS[k] for k in result.metrics}
    else:
        units = {k: RUN_METRIC_UNITS[k] for k in (*METRIC_NAMES, "t_diverged")}
    if "reference_peak_torque" in result.metrics:
        units["reference_peak_torque"] = RUN_METRIC_UNITS["reference_peak_torque"]
    doc = {**result.metrics, "units": units, "run": meta}
    written.append(write_json(out_dir / "metrics.json", doc))
    written.append(write_json(out_dir / "config.json", config_jsonable(cfg)))
    if result.trajectory is not None:
        header, table = trajectory_table(result.trajectory, float(cfg["sim.save_dt"]))
        written.append(write_csv(out_dir / "trajectory.csv", header, table))
        tr = result.trajectory
        st = float(cfg["sim.settle_time"])
        label = title or f"{cfg['controller.kind']} on {cfg['plant.model']} plant"
        if free:
            label = title or f"{cfg['controller.kind']} arm, {cfg['flight.kind']} flight"
            set_point = cfg.get("flight.position", cfg["initial.base_position"])
            fig = figs.plot_free_base(tr, set_point, f"The body: {label}", st)
            written.append(save_figure(fig, out_dir / "base.png"))
            fig = figs.plot_side_view(tr, f"Side view: {label}")
            written.append(save_figure(fig, out_dir / "side_view.png"))
            if animate:
                gif = figs.animate_side_view(tr, f"{label}")
                written.append(atomic_write_bytes(out_dir / "side_view.gif", gif))
        written.append(
            save_figure(figs.plot_states(tr, f"States: {label}", st), out_dir / "states.png")
        )
        written.append(
            save_figure(figs.plot_torques(tr, f"Torques: {label}"), out_dir / "torques.png")
        )
        # What the estimates are depends on the kind; a kind without a model has none to show.
        estimates = CONTROLLER_KINDS[cfg["controller.kind"]].estimates
        if estimates is not None:
            note = figs.ADAPTIVE_NOTE if estimates == "adapted" else figs.MODEL_NOTE
            fig = figs.plot_estimates(tr, f"Estimates: {label}", note)
            written.append(save_figure(fig, out_dir / "estimates.png"))
        written.append(
            save_figure(figs.plot_errors({label: tr}, settle_time=st), out_dir / "errors.png")
        )
    return written
