"""The ``ara-jax`` command line.

Bad input prints one line per problem on stderr, naming the key, and exits with status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from .._errors import AraError

EXIT_BAD_INPUT = 2


def _err(lines) -> int:
    if isinstance(lines, str):
        lines = [lines]
    for line in lines:
        for part in str(line).splitlines():
            print(f"ara-jax: error: {part}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def find_configs_dir(explicit: str | None = None) -> Path:
    """``experiments/configs`` of the working directory, else of the source checkout."""
    if explicit:
        return Path(explicit)
    here = Path.cwd() / "experiments" / "configs"
    if here.is_dir():
        return here
    return Path(__file__).resolve().parents[2] / "experiments" / "configs"


# --------------------------------------------------------------------------- commands
def cmd_validate(args) -> int:
    from .._errors import ConfigError
    from ..config.schema import load_toml, resolve

    problems = []
    for path in args.files:
        try:
            raw = load_toml(path)
            resolve(raw)
            if "sweep" in raw:
                from ..sweeps.spec import parse_sweep

                parse_sweep(raw)
            if "tune" in raw:
                from ..tuning.spec import parse_tune

                parse_tune(raw)
        except ConfigError as e:
            problems += [f"{path}: {p}" for p in e.problems]
        except AraError as e:
            problems.append(f"{path}: {e}")
    if problems:
        return _err(problems)
    for path in args.files:
        print(f"{path}: ok")
    return 0


def cmd_simulate(args) -> int:
    from ..runner import load_config, run, write_run

    cfg = load_config(args.config, args.set or (), args.gains)
    out = Path(args.out)
    _progress(
        f"simulating {cfg['controller.kind']} on the {cfg['plant.model']} plant "
        f"({cfg['sim.t_final']:g} s, {cfg['sim.solver']}, dt = {cfg['sim.dt']:g}) ..."
    )
    t0 = time.perf_counter()
    result = run(cfg)
    write_run(out, cfg, result)
    _progress(f"done in {time.perf_counter() - t0:.1f} s (compile and run); results in {out}/")
    _print_metrics(result.metrics)
    return 0


def _print_metrics(m: dict) -> None:
    if m["diverged"]:
        print(f"DIVERGED at t = {m['t_diverged']} s: no metrics are reported")
        return
    for k, v in m.items():
        if isinstance(v, list):
            print(f"  {k:24s} {v[0]:12.6g} {v[1]:12.6g}")


def cmd_reproduce(args) -> int:
    from ..studies.reproduce import reproduce

    reproduce(Path(args.out), find_configs_dir(args.configs), progress=_progress)
    return 0


def cmd_demo(args) -> int:
    from ..studies.demo import demo

    demo(Path(args.out), find_configs_dir(None), progress=_progress)
    return 0


def cmd_sweep(args) -> int:
    from ..sweeps.cli import run_sweep_command

    return run_sweep_command(args, progress=_progress)


def cmd_bench(args) -> int:
    from ..sweeps.bench import run_bench_command

    return run_bench_command(args, progress=_progress)


def cmd_tune(args) -> int:
    from ..tuning.cli import run_tune_command

    return run_tune_command(args, progress=_progress)


def cmd_export(args) -> int:
    from ..tuning.gains import export_command

    return export_command(args)


def _config_arguments(s: argparse.ArgumentParser, optional: bool) -> None:
    """CONFIG, --set and --gains: how every config-reading command names its scenario."""
    if optional:
        s.add_argument("config", nargs="?", help="TOML config (default: the paper's section 7.2)")
    else:
        s.add_argument("config", help="TOML config")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key")
    s.add_argument("--gains", help="tuned.json whose gains replace the config's")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ara-jax",
        description="Adaptive robust control of an aerial robot arm (Al-Darraji et al. 2021).",
    )
    from .. import __version__

    p.add_argument("--version", action="version", version=f"ara-jax {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="run one closed loop from a TOML config")
    _config_arguments(s, optional=True)
    s.add_argument("--out", default="out/simulate", help="output folder")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("reproduce", help="reproduce the paper's section 7 (Figs. 5-10)")
    s.add_argument("--out", default="out/reproduce")
    s.add_argument("--configs", help="folder with paper_7_1.toml and paper_7_2.toml")
    s.set_defaults(func=cmd_reproduce)

    s = sub.add_parser("validate", help="check config files and report every problem")
    s.add_argument("files", nargs="+")
    s.set_defaults(func=cmd_validate)

    s = sub.add_parser("demo", help="the main job on the embedded defaults (make demo)")
    s.add_argument("--out", default="out")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("sweep", help="run a batched sweep over scenarios")
    _config_arguments(s, optional=False)
    s.add_argument("--out", default="out/sweep")
    s.add_argument("--coordinator", help="HOST:PORT of process 0 (multi-process runs)")
    s.add_argument("--num-processes", type=int)
    s.add_argument("--process-id", type=int)
    s.add_argument("--no-plots", action="store_true")
    s.set_defaults(func=cmd_sweep)

    s = sub.add_parser("bench", help="throughput of the sweep path against NumPy and plain diffrax")
    s.add_argument("--batch", type=int, action="append", help="batch sizes (default 4096)")
    s.add_argument("--t-final", type=float, default=1.0)
    s.add_argument("--x64", action="store_true", help="also measure float64")
    s.add_argument("--skip-plain", action="store_true", help="skip the plain diffeqsolve path")
    s.add_argument("--scaling", type=int, action="append", help="batch sizes for the scaling table")
    s.add_argument("--out", default="out/bench")
    s.set_defaults(func=cmd_bench)

    s = sub.add_parser("tune", help="tune RBF structure and gains (optax or CMA-ES)")
    _config_arguments(s, optional=False)
    s.add_argument("--out", default="out/tune")
    s.add_argument("--resume", action="store_true")
    s.set_defaults(func=cmd_tune)

    s = sub.add_parser("export", help="write the gains of a config as tuned.json")
    _config_arguments(s, optional=True)
    s.add_argument("--out", default="out/tuned.json")
    s.set_defaults(func=cmd_export)
    return p


def main(argv=None) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except AraError as e:
        problems = getattr(e, "problems", None) or [str(e)]
        return _err(problems)
    except KeyboardInterrupt:
        print("ara-jax: interrupted; finished files are kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
