"""The ``ara-jax`` command line.

Bad input prints one line per problem on stderr, naming the key, and exits with status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

from .._errors import AraError, AraNotice
from ._interrupt import EXIT_INTERRUPTED, MESSAGE, Interrupts
from ._notice import show_notice

__all__ = ["entry", "main", "build_parser", "EXIT_BAD_INPUT"]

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
    """The checks of the command that would read each file (``sweep`` for a ``[sweep]``, ``tune``
    for a ``[tune]``, ``simulate`` otherwise; a ``.json`` file is a tuned.json, checked as
    ``--gains`` reads it), every problem listed."""
    from .._errors import Problems
    from ..config.free import readers
    from ..config.gains import apply_gains, load_gains
    from ..config.load import load_raw
    from ..config.schema import resolve
    from ..config.sweep import check_sweep
    from ..config.tune import check_tune

    problems = []
    for path in args.files:
        try:
            if str(path).endswith(".json"):  # tuned gains: the document, then on the defaults
                doc = load_gains(path)
                # A flight block's gains need a base kind that reads [flight] (the coupled
                # model's): the first such kind's defaults then.
                free = {"base": {"motion": readers("flight")[0]}, "plant": {"model": "physical"}}
                on = free if "flight" in doc else {}
                resolve(apply_gains(on, doc))
                continue
            raw = load_raw(path)  # notices (a key the options leave unused) are shown too
            found = Problems()  # a problem both checks find (the config's own) listed once
            for table, check in (("sweep", check_sweep), ("tune", check_tune)):
                if table in raw:
                    found(check, raw)
            if "sweep" not in raw and "tune" not in raw:
                resolve(raw)
            problems += [_at(path, p) for p in found.problems]
        except AraError as e:
            problems += [_at(path, p) for p in getattr(e, "problems", None) or [str(e)]]
    if problems:
        return _err(problems)
    for path in args.files:
        print(f"{path}: ok")
    return 0


def _at(path, problem: str) -> str:
    """A problem of file ``path``, named once (a file error already names it)."""
    return problem if str(problem).startswith(f"{path}:") else f"{path}: {problem}"


def cmd_simulate(args) -> int:
    from ..config.load import load_config
    from ..io.files import prepare_out_dir
    from .outputs import loop_outputs, write_run
    from .run import run

    cfg = load_config(args.config, args.set or (), args.gains)
    shown = loop_outputs(cfg)
    if args.gains:
        from .envelope import warn_outside

        warn_outside(args.gains, cfg)
    if args.animate and not shown.animates:
        return _err([f"--animate: the side view is a free base's, got base.motion = "
                     f"{cfg['base.motion']!r}"])  # fmt: skip
    out = prepare_out_dir(args.out, force=args.force)
    _progress(
        f"simulating {cfg['controller.kind']} on {shown.describe(cfg)} "
        f"({cfg['sim.t_final']:g} s, {cfg['sim.solver']}, dt = {cfg['sim.dt']:g}) ..."
    )
    t0 = time.perf_counter()
    result = run(cfg, programs=_program_cache())
    write_run(out, cfg, result, animate=args.animate)
    _progress(f"done in {time.perf_counter() - t0:.1f} s (compile and run); results in {out}/")
    shown.print_metrics(result.metrics)
    return 0


def _program_cache():
    """The command's kept programs (``app/_programs.py``), beside its compilation cache; None
    where the cache is turned off."""
    from ._cache import cache_dir
    from ._programs import ProgramCache

    folder = cache_dir(os.environ)
    return None if folder is None else ProgramCache(folder.parent / "programs")


def cmd_reproduce(args) -> int:
    from ..io.files import prepare_out_dir
    from .reproduce import reproduce

    configs = find_configs_dir(args.configs)
    out = prepare_out_dir(args.out, force=args.force)
    reproduce(out, configs, progress=_progress)
    return 0


def cmd_demo(args) -> int:
    from ..io.files import prepare_out_dir
    from .demo import demo

    out = prepare_out_dir(args.out, force=args.force)
    demo(out, find_configs_dir(None), progress=_progress, parallel=not args.serial)
    return 0


def cmd_sweep(args) -> int:
    from .sweep import run_sweep_command

    return run_sweep_command(args, progress=_progress)


def find_benchmark() -> Path | None:
    """benchmarks/run.py of the working directory, else of the source checkout (the baseline
    implementations live outside the package: a wheel install has none)."""
    for root in (Path.cwd(), Path(__file__).resolve().parents[2]):
        script = root / "benchmarks" / "run.py"
        if script.is_file():
            return script
    return None


def cmd_bench(args) -> int:
    import runpy

    script = find_benchmark()
    if script is None:
        raise AraError(
            "bench: benchmarks/run.py not found (the benchmark's NumPy and Numba baselines "
            "live in the source checkout, outside the package); run `make bench` there"
        )
    argv = ["--batch", str(args.batch), "--repeat", str(args.repeat)]
    argv += ["--seconds", str(args.seconds), "--out", str(args.out)]
    if args.force:
        argv.append("--force")
    return int(runpy.run_path(str(script), run_name="ara_jax_bench")["main"](argv) or 0)


def cmd_tune(args) -> int:
    from .tune import run_tune_command

    return run_tune_command(args, progress=_progress)


def cmd_identify(args) -> int:
    from .identify import run_identify

    return run_identify(args, progress=_progress)


def cmd_envelope(args) -> int:
    from .envelope import run_envelope_command

    return run_envelope_command(args, progress=_progress)


def cmd_export_c(args) -> int:
    from .export_c import run_export_c_command

    return run_export_c_command(args, progress=_progress)


def cmd_export(args) -> int:
    import json

    from .._version import __version__
    from ..config.gains import gains_from_config, validate_gains, write_gains
    from ..config.load import load_config
    from ..config.sweep import SweepSpec, config_hash
    from ..io.files import check_out_file, to_jsonable

    if args.out is not None:
        check_out_file(args.out, force=args.force)
    cfg = load_config(args.config, args.set or (), args.gains)

    prov = {
        "ara_jax_version": __version__,
        "source": str(args.config) if args.config else "embedded defaults (paper 7.2)",
        "config_sha256": config_hash(cfg, SweepSpec(axes=())),
        "tuned": False,
    }
    doc = gains_from_config(cfg, prov)
    if args.out is None:
        validate_gains(doc)
        print(json.dumps(to_jsonable(doc), indent=2, allow_nan=False))
        return 0
    path = write_gains(args.out, doc)
    print(f"wrote {path}", file=sys.stderr)
    return 0


def _config_arguments(
    s: argparse.ArgumentParser,
    optional: bool,
    name: str = "config",
    what: str = "TOML config",
    metavar: str | None = None,
) -> None:
    """CONFIG, --set and --gains: how every config-reading command names its scenario."""
    if optional:
        s.add_argument(
            name, nargs="?", metavar=metavar, help=f"{what} (default: the paper's section 7.2)"
        )
    else:
        s.add_argument(name, metavar=metavar, help=what)
    s.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a config key, value in TOML syntax (repeatable)",
    )
    s.add_argument(
        "--gains", metavar="TUNED_JSON", help="tuned.json whose gains replace the config's"
    )
    _overlay_argument(s)


def _overlay_argument(s: argparse.ArgumentParser) -> None:
    s.add_argument(
        "--overlay",
        action="append",
        metavar="TOML",
        help="a config overlay (e.g. identify's identified.toml): its keys set as --set would, "
        "before the --set given (repeatable)",
    )


def _out_argument(s: argparse.ArgumentParser, default: str, what: str = "output folder") -> None:
    s.add_argument("--out", default=default, metavar="PATH", help=what)
    s.add_argument(
        "--force",
        action="store_true",
        help="write into a folder (or replace a file) that ara-jax did not create",
    )


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """--help lists each option's default (argparse's formatter, without 'default: None')."""

    def _get_help_string(self, action):
        if action.default in (None, False) or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ara-jax",
        description="Adaptive robust control of an aerial robot arm (Al-Darraji et al. 2021).",
        epilog="Compiled programs are kept between runs in $XDG_CACHE_HOME/ara-jax/jax (else "
        "~/.cache/ara-jax/jax; at most 2 GB, the least recently used removed first), and "
        "simulate's traced programs beside it (programs/), so a second run of a configuration "
        "starts in seconds; ARA_JAX_COMPILATION_CACHE=0 turns both off, "
        "JAX_COMPILATION_CACHE_DIR names another folder.",
        formatter_class=_Help,
    )
    from .._version import __version__

    p.add_argument("--version", action="version", version=f"ara-jax {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def command(name, help):
        return sub.add_parser(name, help=help, description=help, formatter_class=_Help)

    s = command("simulate", "run one closed loop from a TOML config")
    _config_arguments(s, optional=True)
    _out_argument(s, "out/simulate", "output folder (metrics.json, trajectory.csv, figures)")
    s.add_argument(
        "--animate",
        action="store_true",
        help="a free base: also write the side view as side_view.gif",
    )
    s.set_defaults(func=cmd_simulate)

    s = command("reproduce", "reproduce the paper's section 7 (Figs. 5-10)")
    _out_argument(s, "out/reproduce", "output folder (figures, summary.md, summary.json)")
    s.add_argument(
        "--configs",
        metavar="FOLDER",
        help="folder with paper_7_1.toml and paper_7_2.toml (default: experiments/configs)",
    )
    s.set_defaults(func=cmd_reproduce)

    s = command("validate", "check config files (and tuned.json files) and report every problem")
    s.add_argument("files", nargs="+", help="TOML configs, or tuned.json files (.json)")
    s.set_defaults(func=cmd_validate)

    s = command("demo", "the main job on the embedded defaults (make demo)")
    _out_argument(s, "out", "output folder (reproduction, payload sweep, tuning, tuned.json)")
    s.add_argument(
        "--serial",
        action="store_true",
        help="run the three sections one after the other in this process (default: the second "
        "and third each in a process of its own beside the first, their lines shown in order)",
    )
    s.set_defaults(func=cmd_demo)

    s = command("sweep", "run a batched sweep over scenarios")
    _config_arguments(s, optional=False)
    _out_argument(
        s,
        "out/sweep",
        "output folder (results.csv, manifest.json, chunks/, plots; a sweep with structural "
        "axes, e.g. controller.kind, keeps each combination's chunks in parts/NN/, NN its index "
        "in the order given, and draws its figures side by side)",
    )
    s.add_argument("--coordinator", metavar="HOST:PORT", help="process 0's address (multi-process)")
    s.add_argument(
        "--num-processes", type=int, metavar="N", help="processes in a multi-process run"
    )
    s.add_argument("--process-id", type=int, metavar="I", help="this process's index, 0 to N-1")
    s.add_argument("--no-plots", action="store_true", help="write results.csv only, no figures")
    s.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="host threads per device running pieces of each chunk at once (default: one per "
        "CPU this process may use; results are the same bits whatever N)",
    )
    s.add_argument(
        "--metric",
        default=None,
        metavar="NAME",
        help="the results.csv metric the figures show (any metric, without its _1/_2; "
        "default: rms_error_settled, on a free base ee_error_rms_settled and tilt_max)",
    )
    s.set_defaults(func=cmd_sweep)

    s = command(
        "bench", "throughput of the sweep against NumPy (batch last) and Numba (benchmarks/)"
    )
    s.add_argument("--batch", type=int, default=8192, metavar="B", help="scenarios")
    s.add_argument(
        "--repeat", type=int, default=5, metavar="N", help="interleaved runs of each path, median"
    )
    s.add_argument(
        "--seconds", type=float, default=4.0, metavar="S", help="about how long one run takes"
    )
    _out_argument(s, "out/bench", "output folder (bench.json, bench.md)")
    s.set_defaults(func=cmd_bench)

    s = command("tune", "tune RBF structure and gains (optax or CMA-ES)")
    _config_arguments(s, optional=False)
    _out_argument(s, "out/tune", "output folder (tuned.json, history.csv, checkpoints, figures)")
    s.add_argument(
        "--resume",
        action="store_true",
        help="continue from the checkpoint in --out (a run interrupted by Ctrl-C writes one); a "
        "finished run of the same config is left as it is",
    )
    s.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="host threads running the pieces of each batch at once (default: one per CPU this "
        "process may use; tune.pieces sets the cut, and results are the same bits whatever N)",
    )
    s.set_defaults(func=cmd_tune)

    s = command(
        "identify",
        "fit the plant's parameters (payload, friction, link masses...) to logged runs",
    )
    s.add_argument("config", metavar="CONFIG", help="TOML config: everything the fit does not name")
    s.add_argument(
        "logs", nargs="+", metavar="LOG",
        help="logged runs: .csv (columns t, q_1, q_2, tau_1, tau_2[, dq_1, dq_2]), a ROS 2 bag "
        "(sensor_msgs/JointState) or a PX4 .ulg",
    )  # fmt: skip
    s.add_argument(
        "--params", action="append", metavar="KEY,...", required=True,
        help="config keys to fit, comma-separated (plant.payload_mass,disturbance.coulomb,"
        "plant.m[1]); a vector key is one parameter an element",
    )  # fmt: skip
    s.add_argument(
        "--set", action="append", metavar="KEY=VALUE",
        help="override a config key, value in TOML syntax (repeatable): the fit's start",
    )  # fmt: skip
    _overlay_argument(s)
    s.add_argument("--segment", type=float, default=0.1, metavar="S",
                   help="multiple shooting: each segment's length, s")  # fmt: skip
    s.add_argument("--rate", type=float, metavar="HZ", help="the fit's grid (default: the log's)")
    s.add_argument(
        "--substeps", type=int, metavar="N",
        help="RK4 steps a log interval (default: enough for the friction's stiffness, at least 4)",
    )  # fmt: skip
    s.add_argument(
        "--sign-width", type=float, default=5e-4, metavar="RAD_S",
        help="the fit's friction sign: a tanh of this width where the config's is exact",
    )  # fmt: skip
    s.add_argument("--topic", default="/joint_states", help="a ROS 2 bag's JointState topic")
    s.add_argument("--max-steps", type=int, default=100, metavar="N",
                   help="Levenberg-Marquardt steps at most")  # fmt: skip
    _out_argument(
        s, "out/identify", "output folder (identified.toml, identify.json, fit.csv, fit.png)"
    )
    s.set_defaults(func=cmd_identify)

    s = command(
        "envelope", "where the reference can be followed within the actuator's (and rotors') limits"
    )
    _config_arguments(s, optional=False)
    s.add_argument(
        "--axis",
        action="append",
        metavar="KEY=START:STOP[:NUM]",
        help="an axis to map (repeatable; default: [tune.envelope], else the training ranges, "
        "else the [sweep] axes)",
    )
    s.add_argument(
        "--num", type=int, default=None, metavar="N", help="grid points an axis without its own"
    )
    _out_argument(s, "out/envelope", "output folder (envelope.csv, envelope.png)")
    s.set_defaults(func=cmd_envelope)

    s = command("export", "write the gains of a config as tuned.json")
    _config_arguments(s, optional=True)
    s.add_argument(
        "--out", metavar="FILE", help="write the document to FILE (default: print it on stdout)"
    )
    s.add_argument("--force", action="store_true", help="replace FILE if it exists")
    s.set_defaults(func=cmd_export)

    s = command("export-c", "write the sampled controller as C99 for the flight computer")
    _config_arguments(
        s, True, "source", "tuned.json (on the defaults) or a TOML config", "GAINS_OR_CONFIG"
    )
    s.add_argument("--double", action="store_true", help="double precision (default: float)")
    _out_argument(s, "out/c", "output folder (ara_controller.h, ara_controller.c)")
    s.set_defaults(func=cmd_export_c)
    return p


def main(argv=None, interrupts=None) -> int:
    """The command with arguments ``argv``; returns its exit status. ``interrupts``: the
    process's :class:`~ara_jax.app._interrupt.Interrupts` where :func:`entry` installed one."""
    from ..io.files import os_error_text

    os.environ.setdefault("MPLBACKEND", "Agg")
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # the command's own usage, not the top level's
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        sub.choices[args.command].error(f"unrecognized arguments: {' '.join(extra)}")
    args.interrupts = interrupts
    try:
        if getattr(args, "overlay", None):
            from ..config.load import overlay_overrides

            args.set = [*overlay_overrides(args.overlay), *(args.set or [])]
        with warnings.catch_warnings():
            warnings.simplefilter("always", AraNotice)
            warnings.showwarning = show_notice
            return int(args.func(args) or 0)
    except AraError as e:
        problems = getattr(e, "problems", None) or [str(e)]
        return _err(problems)
    except OSError as e:
        # A file-system problem the checks before the run could not foresee (a disk filling, a
        # folder removed under us): one line, and what was finished stays on disk.
        return _err(os_error_text(e))
    except KeyboardInterrupt:
        if interrupts is not None:
            interrupts.say_once()
        else:
            print(MESSAGE, file=sys.stderr)
        return EXIT_INTERRUPTED


def entry() -> int:
    """The ``ara-jax`` command (and ``python -m ara_jax``): :func:`main` in a process that takes
    Ctrl-C as ``app/_interrupt.py`` says (installed first, before JAX is imported: exit 130 at
    any moment), started with the command's XLA options (``app/_xla.py``: those of the program
    its configuration names, the whole free-flying robot's or the arm's), set before JAX starts
    its backend, and JAX's 64-bit mode on (what a float64 run needs; the float32 programs are the
    same with it)."""
    interrupts = Interrupts()
    interrupts.install()
    try:
        from .._x64 import ensure_x64
        from ._cache import configure_cache
        from ._xla import configure_process, runs_free_base

        argv = sys.argv[1:]
        configure_process(os.environ, free_base=runs_free_base(argv), sweep=argv[:1] == ["sweep"])
        configure_cache(os.environ)
        ensure_x64()
        code = main(interrupts=interrupts)
    except KeyboardInterrupt:  # while JAX was being imported
        code = EXIT_INTERRUPTED
    if code == EXIT_INTERRUPTED:
        interrupts.exit_now()  # no interpreter shutdown while XLA's threads may still work
    return code


if __name__ == "__main__":
    sys.exit(entry())
