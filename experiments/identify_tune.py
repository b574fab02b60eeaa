"""Identify, then tune on what was identified (docs/identify.md#tune).

One MuJoCo log of the true arm (tests/mujoco_logs.py, seed 0) is fitted from the nominal config
by ``ara-jax identify``; then experiments/identify_tune.toml is tuned three times, its plant from
an overlay each: the true parameters, the identified ones (identified.toml as written), the
nominal ones. Each tuned.json (and the paper's gains) then runs on the true plant's held-out
seeds (``ara-jax sweep --overlay true.toml --gains ...``); the table is each joint's mean
``rms_error_settled`` there and its ratio to the gains tuned on the truth.

    python experiments/identify_tune.py [--out out/identify_tune] [--steps N] [--seeds 0,1,2]
                                        [--report]

``--steps``: CMA-ES's steps for each tuning run (``tune.steps``; the config's 10 where not
given); ``--seeds``: CMA-ES's seeds (``tune.seed``; the config's 0 where not given), the three
plants tuned once per seed (into ``OUT/seed_S/``), so that the optimiser's own spread stands
beside the plants' difference; ``--report``: the table again from the runs already in ``--out``.
Besides each joint's settled RMS, the table gives the held-out value of the tuner's own
objective (the tracking integral after the settle time plus the torque terms, with the config's
weights, averaged over the held-out seeds), which is what the tuning minimised.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from mujoco_logs import TRUE, arm_log, write_csv  # noqa: E402

NOMINAL = {"plant.payload_mass": 0.3, "plant.m": [1.0, 1.0], "disturbance.coulomb": [1.5, 1.5],
           "disturbance.viscous": [0.2, 0.2]}  # fmt: skip
PLANT_KEYS = ("plant.payload_mass", "plant.m", "disturbance.coulomb", "disturbance.viscous")


def overlay(values: dict) -> str:
    tables: dict[str, list[str]] = {}
    for k in PLANT_KEYS:
        table, name = k.rsplit(".", 1)
        tables.setdefault(table, []).append(f"{name} = {json.dumps(values[k])}")
    return "\n".join(f"[{t}]\n" + "\n".join(lines) for t, lines in tables.items()) + "\n"


def run(argv: list[str]) -> None:
    from ara_jax.app.main import main

    t = time.perf_counter()
    code = main(argv)
    print(f"  {' '.join(argv[:2])}: exit {code} in {time.perf_counter() - t:.0f} s", flush=True)
    if code != 0:
        raise SystemExit(code)


def held_out(results: Path, cfg: dict) -> dict:
    """On the held-out seeds (their mean): each joint's ``rms_error_settled`` (rad), and the
    tuner's objective (``tune/problem.py``: ``int_{t_s}^T |e|^2 dt + w_tau int |tau|^2 dt +
    w_tv TV(tau)`` over both joints) with ``cfg``'s weights, settle time and horizon."""
    from ara_jax.tune.problem import LossSpec

    with open(results) as f:
        rows = list(csv.DictReader(f))
    T, ts = cfg["sim"]["t_final"], cfg["sim"]["settle_time"]
    tune = cfg["tune"]
    defaults = LossSpec()
    w_tau = tune.get("weight_torque", defaults.weight_torque)
    w_tv = tune.get("weight_variation", defaults.weight_variation)

    def objective(r):
        return sum(
            (T - ts) * float(r[f"rms_error_settled_{j}"]) ** 2
            + w_tau * T * float(r[f"rms_torque_{j}"]) ** 2
            + w_tv * T * float(r[f"torque_variation_{j}"])
            for j in (1, 2)
        )

    n = len(rows)
    return {
        "rms_error_settled": [sum(float(r[f"rms_error_settled_{j}"]) for r in rows) / n
                              for j in (1, 2)],
        "objective": sum(objective(r) for r in rows) / n,
    }  # fmt: skip


def tune_and_hold_out(
    out: Path, cfg: Path, raw: dict, overlays: dict, steps, seed, run_them: bool = True
) -> dict:
    """The three plants tuned with CMA-ES's ``seed`` and ``steps`` (None: the config's) into
    ``out``, then every tuned.json (and the paper's gains) on the true plant's held-out seeds:
    :func:`held_out` of each. ``run_them`` False: only read what an earlier run left there."""
    if run_them:
        sets = [] if steps is None else ["--set", f"tune.steps={steps}"]
        sets += [] if seed is None else ["--set", f"tune.seed={seed}"]
        for name, ov in overlays.items():
            run(["tune", str(cfg), "--overlay", str(ov), *sets, "--out",
                 str(out / f"tune_{name}"), "--force"])  # fmt: skip
        gains = {"paper": None, **{n: out / f"tune_{n}" / "tuned.json" for n in overlays}}
        for name, g in gains.items():
            argv = ["sweep", str(cfg), "--overlay", str(overlays["true"]), "--out",
                    str(out / f"heldout_{name}"), "--no-plots", "--force"]  # fmt: skip
            run(argv + ([] if g is None else ["--gains", str(g)]))
    names = ["paper", *overlays]
    return {n: held_out(out / f"heldout_{n}" / "results.csv", raw) for n in names}


def report(label: str, table: dict) -> dict:
    """Print a row for each gains of ``table`` (:func:`held_out`'s figures by name), labelled
    ``label``, with its ratios to the gains tuned on the truth; returns the figures with them."""
    ref = table["true"]
    rows = {}
    for name, d in table.items():
        e, L = d["rms_error_settled"], d["objective"]
        over = [a / b for a, b in zip(e, ref["rms_error_settled"])] + [L / ref["objective"]]
        rows[name] = {**d, "over_true": over}
        print(f"{label:>4s} {name:14s} {e[0]:13.5g} {e[1]:13.5g} {L:11.5g}  "
              f"{over[0]:.3f} / {over[1]:.3f} / {over[2]:.4f}")  # fmt: skip
    return rows


def main(argv=None):
    import tomllib

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/identify_tune")
    ap.add_argument("--steps", type=int, default=None, help="tune.steps of each tuning run")
    ap.add_argument("--seeds", default=None, help="tune.seed of the runs, comma-separated")
    ap.add_argument("--report", action="store_true", help="the table from the runs in --out")
    args = ap.parse_args(argv)
    out = Path(args.out)
    cfg = ROOT / "experiments" / "identify_tune.toml"
    raw = tomllib.loads(cfg.read_text())
    seeds = [None] if args.seeds is None else [int(s) for s in args.seeds.split(",")]
    overlays = {
        "true": out / "true.toml",
        "identified": out / "identify" / "identified.toml",
        "nominal": out / "nominal.toml",
    }
    if not args.report:
        out.mkdir(parents=True, exist_ok=True)
        plants = {"true": {k: TRUE[k] for k in PLANT_KEYS}, "nominal": NOMINAL}
        for name, values in plants.items():
            (out / f"{name}.toml").write_text(overlay(values))
        log = write_csv(arm_log(0, friction="applied"), out / "log.csv")
        # The logged robot as its owner believes it to be (the nominal values, no motor model:
        # the MuJoCo arm has none), fitted to its log.
        run(["identify", str(ROOT / "experiments" / "tour" / "arm.toml"), str(log), "--params",
             "plant.payload_mass,plant.m[1],disturbance.coulomb,disturbance.viscous",
             "--out", str(out / "identify"), "--force"])  # fmt: skip
    tables = {}
    for seed in seeds:
        where = out if seed is None else out / f"seed_{seed}"
        tables[seed] = tune_and_hold_out(
            where, cfg, raw, overlays, args.steps, seed, run_them=not args.report
        )
    print(f"{'seed':>4s} {'gains tuned on':14s} {'joint 1 (rad)':>13s} {'joint 2 (rad)':>13s} "
          f"{'objective':>11s}  over the truth's (joint 1 / joint 2 / objective)")  # fmt: skip
    doc = {str(seed): report(str(seed), table) for seed, table in tables.items()}
    if len(tables) > 1:
        names = list(next(iter(tables.values())))
        mean = {n: {"rms_error_settled": [sum(t[n]["rms_error_settled"][j] for t in
                    tables.values()) / len(tables) for j in (0, 1)],
                    "objective": sum(t[n]["objective"] for t in tables.values()) / len(tables)}
                for n in names}  # fmt: skip
        doc["mean"] = report("mean", mean)
    (out / "identify_tune.json").write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
