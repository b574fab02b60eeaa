"""The files of one run: metrics.json, config.json, trajectory.csv and its figures (what
``ara-jax simulate`` writes)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from .._version import __version__
from ..config.free import config_loop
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

__all__ = ["write_run", "LoopOutputs", "LOOP_OUTPUTS", "loop_outputs"]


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
    shown = loop_outputs(cfg)
    meta["base"] = cfg["base.motion"]
    meta.update(shown.meta(cfg))
    units = shown.units(result.metrics)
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
        label = title or shown.label(cfg)
        written += shown.figures(out_dir, cfg, tr, label, animate)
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


# --------------------------------------------------------------------------- each loop's outputs
class LoopOutputs(NamedTuple):
    """How the command shows a run of one loop (:data:`~ara_jax.sim.loops.LOOPS`): ``describe``
    what it simulates (a phrase, from the resolved config), ``label`` a figure's title,
    ``meta(cfg)`` its entries of metrics.json's ``run``, ``units(metrics)`` the unit of each of
    its metrics, ``figures(out_dir, cfg, trajectory, label, animate)`` the figures beyond every
    loop's (the paths written), ``print_metrics(metrics)`` the terminal's table, and whether
    ``--animate`` has something to draw (``animates``)."""

    describe: Callable[[dict], str]
    label: Callable[[dict], str]
    meta: Callable[[dict], dict]
    units: Callable[[dict], dict]
    figures: Callable[..., list]
    print_metrics: Callable[[dict], None]
    animates: bool


def _body_figures(out_dir, cfg, tr, label, animate) -> list[Path]:
    """The whole robot's body (base.png), its side view (side_view.png, with ``animate`` also
    side_view.gif)."""
    from . import figures as figs

    st = float(cfg["sim.settle_time"])
    set_point = cfg.get("flight.position", cfg["initial.base_position"])
    fig = figs.plot_free_base(tr, set_point, f"The body: {label}", st)
    written = [save_figure(fig, out_dir / "base.png")]
    fig = figs.plot_side_view(tr, f"Side view: {label}")
    written.append(save_figure(fig, out_dir / "side_view.png"))
    if animate:
        gif = figs.animate_side_view(tr, f"{label}")
        written.append(atomic_write_bytes(out_dir / "side_view.gif", gif))
    return written


def _print_free_metrics(m: dict) -> None:
    """A free base's metrics: the whole robot's (a number each), the arm's (per joint), the
    feasibility figures (per joint, per rotor: their range)."""
    units = FREE_RUN_METRIC_UNITS
    if m["diverged"]:
        print("DIVERGED (a non-finite state, or past sim.tilt_bound or sim.position_bound): the")
        print("  metrics below are of the whole run, None where not finite")
    for k, v in m.items():
        u = units.get(k, "")
        if isinstance(v, bool):
            continue
        if isinstance(v, list) and len(v) == 2:
            print(f"  {k:26s} {v[0]:12.6g} {v[1]:12.6g}  {u} (joint 1, joint 2)")
        elif isinstance(v, list):
            print(f"  {k:26s} {min(v):12.6g} {max(v):12.6g}  {u} (min, max over the rotors)")
        elif v is not None:
            print(f"  {k:26s} {v:12.6g}  {u}")


def _print_metrics(m: dict) -> None:
    """The arm's metrics, a column per joint."""
    units = RUN_METRIC_UNITS
    if m["diverged"]:
        print(f"DIVERGED at t = {m['t_diverged']} s: no metrics are reported")
        return
    print(f"  {'metric':24s} {'joint 1':>12s} {'joint 2':>12s}  unit")
    for k, v in m.items():
        if isinstance(v, list):
            print(f"  {k:24s} {v[0]:12.6g} {v[1]:12.6g}  {units.get(k, '')}")


#: The outputs of each loop, by its name (one entry a loop: tests/test_loops.py checks that
#: every loop has one).
LOOP_OUTPUTS = {
    "prescribed": LoopOutputs(
        describe=lambda cfg: f"the {cfg['plant.model']} plant",
        label=lambda cfg: f"{cfg['controller.kind']} on {cfg['plant.model']} plant",
        meta=lambda cfg: {},
        units=lambda m: {k: RUN_METRIC_UNITS[k] for k in (*METRIC_NAMES, "t_diverged")},
        figures=lambda *args: [],
        print_metrics=_print_metrics,
        animates=False,
    ),
    "coupled": LoopOutputs(
        describe=lambda cfg: (
            f"the free-flying robot ({cfg['flight.kind']} flight, "
            f"{cfg['rotors.positions'].shape[0]} rotors)"
        ),
        label=lambda cfg: f"{cfg['controller.kind']} arm, {cfg['flight.kind']} flight",
        meta=lambda cfg: {"flight": cfg["flight.kind"]},
        units=lambda m: {k: FREE_RUN_METRIC_UNITS[k] for k in m},
        figures=_body_figures,
        print_metrics=_print_free_metrics,
        animates=True,
    ),
}


def loop_outputs(cfg: dict) -> LoopOutputs:
    """The outputs of the loop that runs a resolved config (:data:`LOOP_OUTPUTS`)."""
    return LOOP_OUTPUTS[config_loop(cfg).name]
