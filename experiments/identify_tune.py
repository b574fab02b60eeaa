"""Identify, then tune on what was identified (docs/identify.md#tune).

One MuJoCo log of the true arm (tests/mujoco_logs.py, seed 0) is fitted from the nominal config
by ``ara-jax identify``; then experiments/identify_tune.toml is tuned three times, its plant from
an overlay each: the true parameters, the identified ones (identified.toml as written), the
nominal ones. Each tuned.json (and the paper's gains) then runs on the true plant's held-out
seeds (``ara-jax sweep --overlay true.toml --gains ...``); the table is each joint's mean
``rms_error_settled`` there and its ratio to the gains tuned on the truth.

    python experiments/identify_tune.py [--out out/identify_tune]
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


def held_out(results: Path) -> list[float]:
    with open(results) as f:
        rows = list(csv.DictReader(f))
    return [sum(float(r[f"rms_error_settled_{j}"]) for r in rows) / len(rows) for j in (1, 2)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/identify_tune")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = ROOT / "experiments" / "identify_tune.toml"
    plants = {"true": {k: TRUE[k] for k in PLANT_KEYS}, "nominal": NOMINAL}
    for name, values in plants.items():
        (out / f"{name}.toml").write_text(overlay(values))
    log = write_csv(arm_log(0, friction="applied"), out / "log.csv")
    # The logged robot as its owner believes it to be (the nominal values, no motor model: the
    # MuJoCo arm has none), fitted to its log.
    run(["identify", str(ROOT / "experiments" / "tour" / "arm.toml"), str(log), "--params",
         "plant.payload_mass,plant.m[1],disturbance.coulomb,disturbance.viscous",
         "--out", str(out / "identify"), "--force"])  # fmt: skip
    overlays = {
        "true": out / "true.toml",
        "identified": out / "identify" / "identified.toml",
        "nominal": out / "nominal.toml",
    }
    table = {}
    for name, ov in overlays.items():
        run(["tune", str(cfg), "--overlay", str(ov), "--out", str(out / f"tune_{name}"), "--force"])
    gains = {"paper": None, **{n: out / f"tune_{n}" / "tuned.json" for n in overlays}}
    for name, g in gains.items():
        sw = out / f"heldout_{name}"
        argv = ["sweep", str(cfg), "--overlay", str(overlays["true"]), "--out", str(sw),
                "--no-plots", "--force"]  # fmt: skip
        if g is not None:
            argv += ["--gains", str(g)]
        run(argv)
        table[name] = held_out(sw / "results.csv")
    ref = table["true"]
    doc = {
        name: {"rms_error_settled": v, "over_true": [a / b for a, b in zip(v, ref)]}
        for name, v in table.items()
    }
    (out / "identify_tune.json").write_text(json.dumps(doc, indent=1))
    print(f"{'gains tuned on':12s} {'joint 1 (rad)':>14s} {'joint 2 (rad)':>14s}  over the truth's")
    for name, d in doc.items():
        e, r = d["rms_error_settled"], d["over_true"]
        print(f"{name:12s} {e[0]:14.5g} {e[1]:14.5g}  {r[0]:.3f} / {r[1]:.3f}")


if __name__ == "__main__":
    main()
