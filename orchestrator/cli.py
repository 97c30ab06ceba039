"""The `orchestrator` command: build, simulate, tune, campaign, report, export-ssp, export-fmu, host-env, bench.

Bad input is a one-line error naming what is wrong and exit status 2, before anything is
written; a co-simulation that fails is data: its samples and reason are written, exit status 1.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import math
import os
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from fmus.components.problem import CONTROLLER_KINDS, PARAMETER_KIND
from orchestrator.cosim.errors import ConfigError, RunError
from orchestrator.cosim.loader import load_system
from orchestrator.cosim.master import STEPPERS, resolve_stepper
from orchestrator.cosim.system import ALGORITHMS, SystemDescription, default_fmu_dir
from orchestrator.study import builtin_study


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        with _writing(args):
            if getattr(args, "stepper", None):  # refused here, before anything runs, when it cannot be
                resolve_stepper(args.stepper)
            return args.command(args)
    except ConfigError as error:  # the input: the user's to fix
        print(f"orchestrator {args.name}: error: {error}", file=sys.stderr)
        return 2
    except RunError as error:  # a fault at run time: reported like a failed run
        print(f"orchestrator {args.name}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"orchestrator {args.name}: interrupted", file=sys.stderr)
        return 130


_FAULTS = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded", errno.EIO: "I/O error"}


@contextlib.contextmanager
def _writing(args: argparse.Namespace) -> Iterator[None]:
    """The one guard around what a command writes: its output folder is checked before anything
    runs; a file that cannot be written becomes one line (ConfigError, exit 2: the path given;
    RunError, exit 1: a full disk, an I/O fault or an OSError naming no file, with how to go on); a folder this command
    created and left empty is removed, so a refused or failed command leaves nothing behind."""
    out = _output_folder(args)
    created = [] if out is None else [p for p in (out, *out.parents) if not _exists(p)]
    try:
        if out is not None:
            check_writable(out)
        try:
            yield
        except BrokenPipeError:  # `orchestrator simulate | head -1`: the reader left; files are written
            with contextlib.suppress(OSError, ValueError):  # no second error when Python flushes stdout
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            raise RunError("standard output was closed before the command finished printing") from None
        except OSError as error:
            if error.errno in _FAULTS:  # writing: the file, else the folder written into
                stored = args.name in ("tune", "campaign") and any(
                    (args.out / name).exists() for name in ("checkpoint.json", "campaign.sqlite")
                )  # a tune's last iteration, a campaign's finished runs
                again = "continue with --resume" if stored else "run the command again"
                where = error.filename or _output_folder(args) or "writing"
                raise RunError(f"{where}: {_FAULTS[error.errno]}; free some space, then {again}") from None
            if error.filename:  # a path the user gave, or one inside it: theirs to fix
                raise ConfigError(f"{error.filename}: {error.strerror}") from None
            raise RunError(str(error) or type(error).__name__) from None  # a fault of the machine or network
    except BaseException:
        for folder in created:  # the deepest first
            with contextlib.suppress(OSError):
                folder.rmdir()  # only when empty
        raise


def _output_folder(args: argparse.Namespace) -> Path | None:
    """The folder a command writes into: --out, the folder of an exported file, report's DIR."""
    if args.name == "report":
        return args.dir
    out = getattr(args, "out", None)
    return out.parent if out is not None and args.name.startswith("export-") else out


def _exists(path: Path) -> bool:
    try:
        return path.exists()
    except OSError:  # a name too long: check_writable names it
        return False


def check_writable(folder: Path) -> None:
    """Refuse (ConfigError) an output folder that cannot be made or written: a name longer than
    the file system allows, a file in its place or on its path, a folder where nothing can be made."""
    limit = os.pathconf("/", "PC_NAME_MAX")
    long = next((part for part in folder.parts if len(os.fsencode(part)) > limit), None)
    if long is not None:
        raise ConfigError(
            f"output folder {long[:24]}...: a name of {len(os.fsencode(long))} bytes, longer than the {limit} a "
            f"file name may have"
        )
    existing = next(p for p in (folder, *folder.absolute().parents) if _exists(p))
    if not existing.is_dir():
        raise ConfigError(f"output folder {folder}: {existing} is a file, not a folder")
    try:  # a folder made and removed: the one test that a read-only mount, /sys or an ACL passes too
        os.rmdir(tempfile.mkdtemp(prefix=".cstr-writable-", dir=existing))
    except OSError as error:
        raise ConfigError(f"output folder {folder}: cannot write in {existing} ({error.strerror})") from None


class _Parser(argparse.ArgumentParser):
    """argparse's parser whose refusals are one line (exit 2) like the suite's, without the usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (--help lists the options)\n")


def _count(text: str) -> int:
    """An argparse type: a whole number >= 1 (repeats, iterations, designs)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be a whole number >= 1")
    return value


def _seconds(text: str) -> float:
    """An argparse type: a finite number > 0 (a horizon, a wait)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return value


def _no_figures_argument(command: argparse.ArgumentParser) -> None:
    """--no-figures: the result files without the PNGs (scripted sweeps; matplotlib is not imported)."""
    command.add_argument("--no-figures", action="store_true", help="write the result files but no PNG figures")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="orchestrator", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(required=True, metavar="COMMAND")
    _add_build(commands)
    _add_simulate(commands)
    _add_tune(commands)
    _add_campaign(commands)
    _add_others(commands)
    _add_bench(commands)
    return parser


def _add_build(commands) -> None:
    """`orchestrator build`."""
    build = commands.add_parser("build", help="build the FMUs")
    build.add_argument("--out", type=Path, help="folder for the FMUs (default build/fmus; build/native with --native)")
    build.add_argument(
        "--native",
        action="store_true",
        help="build the FMUs from C sources (linux64, win64, darwin64 binaries and sources/)",
    )
    build.add_argument(
        "--fmi",
        type=int,
        choices=(2, 3),
        default=2,
        help="FMI version of the native FMUs: 2 (default) or 3 (x86_64-linux, x86_64-windows; build/native3)",
    )
    build.set_defaults(command=_build, name="build")


def _add_simulate(commands) -> None:
    """`orchestrator simulate`."""
    simulate = commands.add_parser("simulate", help="co-simulate a system and write results and figures")
    _system_arguments(simulate)
    simulate.add_argument(
        "--verify", action="store_true", help="compare with a monolithic solve_ivp integration (paper loop only)"
    )
    simulate.add_argument("--out", type=Path, required=True, help="folder for result.csv, metrics.json, figures")
    _no_figures_argument(simulate)
    _stepper_argument(simulate)
    simulate.set_defaults(command=_simulate, name="simulate")


def _add_tune(commands) -> None:
    """`orchestrator tune`."""
    tune = commands.add_parser("tune", help="tune the gains with I-GWO (or the paper's GWO, PSO, GA) through the FMUs")
    tune_source = tune.add_mutually_exclusive_group()
    tune_source.add_argument("--config", type=Path, help="TOML file with a [tune] table (bounds, weights, budget, ...)")
    tune_source.add_argument(
        "--study", type=Path, help="a study file: its loop, roles and [tune] table (gains by component.parameter)"
    )
    tune.add_argument(
        "--controller", choices=tuple(CONTROLLER_KINDS), help="design to tune (default fl: epsilon, L1, L2, k_e)"
    )
    tune.add_argument(
        "--optimizer",
        help="igwo (default), gwo (the paper's Algorithm 1), pso or ga; with --objectives mogwo-cd (default), mogwo "
        "or nsga2",
    )
    tune.add_argument("--wolves", type=int, help="population size (default 30, at least 4)")
    tune.add_argument("--iterations", type=int, help="iterations (default 50)")
    tune.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    tune.add_argument("--seed", type=int, help="random seed (default 0)")
    tune.add_argument("--step", type=float, help="tuning communication step (default 0.02)")
    tune.add_argument(
        "--require",
        action="append",
        default=[],
        metavar="NAME<=VALUE",
        help="an upper limit on a per-run metric, e.g. peak_abs_u<=60 (repeatable; adds to [tune.requirements])",
    )
    tune.add_argument("--space", help="paper (default: epsilon, L1, L2, k_e) or effective (l1, l2, k_e)")
    tune.add_argument(
        "--objectives", type=lambda text: tuple(text.split(",")), help="a front of 2-3 objectives, e.g. itae,effort"
    )
    tune.add_argument("--resume", action="store_true", help="continue the interrupted tune in --out")
    tune.add_argument("--fmu-dir", type=Path, help="folder of the FMUs (default build/fmus; built when missing)")
    tune.add_argument("--out", type=Path, required=True, help="folder for tune.json, convergence.csv, figures")
    _no_figures_argument(tune)
    _stepper_argument(tune)
    tune.set_defaults(command=_tune, name="tune")


def _add_campaign(commands) -> None:
    """`orchestrator campaign`."""
    campaign = commands.add_parser("campaign", help="Monte Carlo co-simulation campaign comparing controllers")
    campaign_source = campaign.add_mutually_exclusive_group()
    campaign_source.add_argument("--config", type=Path, help="TOML file with a [campaign] table")
    campaign_source.add_argument(
        "--study", type=Path, help="a study file: its loop, roles and [campaign] table (ranges, controllers)"
    )
    campaign.add_argument("--runs", type=int, help="draws (default 30)")
    campaign.add_argument(
        "--sampler",
        help="random (default), lhs, sobol, vertices, cases, or saltelli (--runs N base samples, N(2k+2) runs; "
        "Sobol indices in sensitivity.json)",
    )
    campaign.add_argument("--seed", type=int, help="random seed (default 0)")
    campaign.add_argument(
        "--tune",
        type=Path,
        action="append",
        default=[],
        help="a tune.json whose design joins the comparison (repeatable)",
    )
    engine = campaign.add_mutually_exclusive_group()
    engine.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    engine.add_argument("--scheduler", help="a Dask scheduler address, e.g. tcp://127.0.0.1:8786")
    campaign.add_argument(
        "--worker-wait",
        type=_seconds,
        default=60.0,
        metavar="S",
        help="with --scheduler: stop (resumable) after S seconds without any worker (default 60)",
    )
    campaign.add_argument("--resume", action="store_true", help="complete the interrupted campaign in --out")
    campaign.add_argument("--fmu-dir", type=Path, help="folder of the FMUs (default build/fmus; built when missing)")
    campaign.add_argument("--out", type=Path, required=True, help="folder for campaign.sqlite, runs.csv, report")
    campaign.add_argument(
        "--no-report",
        action="store_true",
        help="skip report.html and its figures (write them later with `orchestrator report DIR`)",
    )
    campaign.add_argument(
        "--traces-csv",
        action="store_true",
        help="also export traces.parquet as traces/<controller>/run<k>.csv (with --resume: of a finished campaign)",
    )
    campaign.add_argument(
        "--cases",
        type=Path,
        metavar="FILE",
        help="run the cases of FILE's [campaign] cases list (e.g. a --worst search's worst_cases.toml)",
    )
    worst = campaign.add_argument_group("worst plant (instead of the Monte Carlo runs; docs/campaigns.md)")
    worst.add_argument(
        "--worst",
        metavar="METRIC",
        help="search the ranges, per controller, for the point that maximizes METRIC (or `margin`: the least "
        "margin to the requirements); writes worst.json and worst_cases.toml",
    )
    worst.add_argument("--optimizer", help="with --worst: igwo (default), gwo, pso or ga")
    worst.add_argument("--population", type=int, help="with --worst: points per iteration (default 10)")
    worst.add_argument("--iterations", type=int, help="with --worst: iterations (default 10)")
    worst.add_argument(
        "--falsify", action="store_true", help="with --worst: stop once a run breaks a requirement (or fails)"
    )
    _stepper_argument(campaign)
    campaign.set_defaults(command=_campaign, name="campaign")


def _add_others(commands) -> None:
    """`orchestrator report`, `export-ssp`, `export-fmu` and `host-env`."""
    report = commands.add_parser("report", help="write DIR/report.html for a campaign folder")
    report.add_argument("dir", type=Path, metavar="DIR", help="the campaign folder (the --out of a campaign)")
    report.set_defaults(command=_report, name="report")

    export_ssp = commands.add_parser("export-ssp", help="write the loop as an SSP 1.0 archive for other FMI tools")
    _system_arguments(export_ssp)
    export_ssp.add_argument("--tune", type=Path, help="a tune.json whose tuned gains the archive carries")
    export_ssp.add_argument("--out", type=Path, required=True, help="the archive to write, e.g. loop.ssp")
    export_ssp.set_defaults(command=_export_ssp, name="export-ssp")

    export_fmu = commands.add_parser(
        "export-fmu", help="write the whole loop as one co-simulation FMU (fmpy's container FMU)"
    )
    _system_arguments(export_fmu, recording=False)
    export_fmu.add_argument("--tune", type=Path, help="a tune.json whose tuned gains become the FMU's start values")
    export_fmu.add_argument("--out", type=Path, required=True, help="the FMU to write, e.g. ClosedLoop.fmu")
    export_fmu.set_defaults(command=_export_fmu, name="export-fmu")

    host_env = commands.add_parser(
        "host-env",
        help="the environment a C host needs for these FMUs (LD_PRELOAD, PYTHONHOME): print it, or run COMMAND with it",
    )
    host_env.add_argument(
        "host_command",
        nargs=argparse.REMAINDER,
        metavar="COMMAND",
        help="a host to run with the environment (default: print shell exports)",
    )
    host_env.set_defaults(command=_host_env, name="host-env")


def _add_bench(commands) -> None:
    """`orchestrator bench`."""
    bench = commands.add_parser("bench", help="measure the master against the FMI-call floor and a monolithic RK4")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--repeats", type=_count, default=5, help="runs per figure; the median is reported")
    bench.add_argument("--stop", type=_seconds, default=4.0, help="horizon of each timed run (step 0.001)")
    bench.add_argument(
        "--fmu-dir", type=Path, default=default_fmu_dir(), help="folder of the FMUs to time (default build/fmus)"
    )
    bench.add_argument(
        "--native-dir", type=Path, help="folder of the native FMUs (default build/native; built when missing)"
    )
    bench.add_argument(
        "--tune-iterations",
        type=_count,
        default=50,
        help="iterations of the timed tune (the paper's 50; fewer are scaled)",
    )
    bench.add_argument(
        "--naive-evaluations", type=_count, default=20, help="designs timed the naive way (spread over the tune)"
    )
    bench.add_argument(
        "--skip",
        action="append",
        default=[],
        choices=("tune", "optimizers", "campaign", "native", "overhead", "certificate"),
        help="leave out the tuning, optimizer, campaign, native tune-and-campaign, overhead or certificate rows "
        "(repeatable: --skip tune --skip campaign)",
    )
    bench.add_argument(
        "--overhead-repeats", type=_count, default=3, help="interleaved rounds of the overhead rows (the median)"
    )
    bench.add_argument(
        "--long",
        action="store_true",
        help="add the long rows: a campaign of 10,000 runs to the overhead rows, MOGWO-CD and MOGWO against NSGA-II "
        "on the paper's front (about 110 s) and the EHGO-FL tune with and without multi-fidelity (about 60 s)",
    )
    _stepper_argument(bench)
    bench.set_defaults(command=_bench, name="bench")


def _stepper_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stepper",
        choices=STEPPERS,
        help="the master's stepping loop: compiled (default, where it was built) or python; both give the same samples",
    )


def _system_arguments(parser: argparse.ArgumentParser, recording: bool = True) -> None:
    """The options that describe a system; `recording=False` leaves out the coupling and the
    recording interval (a closed-loop FMU fixes its coupling, its host chooses what it records)."""
    parser.add_argument(
        "--config",
        "--study",
        dest="config",
        type=Path,
        help="a study or system description (TOML) or an SSP archive (.ssp) (default: the built-in study of "
        "--controller)",
    )
    parser.add_argument(
        "--controller",
        choices=tuple(CONTROLLER_KINDS),
        default="fl",
        help="built-in loop when no --config: "
        + ", ".join(f"{kind.name} ({kind.label})" for kind in CONTROLLER_KINDS.values()),
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="COMPONENT.PARAM=VALUE", help="override a parameter (repeatable)"
    )
    parser.add_argument("--step", type=float, help="communication step")
    parser.add_argument("--stop", type=float, help="stop time")
    if recording:
        parser.add_argument("--output-interval", type=float, help="recording interval (a multiple of the step)")
        parser.add_argument("--algorithm", choices=ALGORITHMS, help="coupling: gauss-seidel (default) or jacobi")
    else:
        parser.set_defaults(output_interval=None, algorithm=None)
    parser.add_argument("--fmu-dir", type=Path, help="folder of the FMUs (default build/fmus; built when missing)")


def load_system_from_args(args: argparse.Namespace) -> SystemDescription:
    """The system the arguments describe, with --set and experiment overrides applied."""
    fmu_dir, controller, tuned = args.fmu_dir, args.controller, {}
    if getattr(args, "tune", None) is not None:  # a tuned design: its controller kind and gains
        from orchestrator.controllers import ControllerSpec, read_tune_json

        tune = read_tune_json(args.tune, f"--tune {args.tune}")  # its shape, named as the flag
        spec = ControllerSpec.from_dict({"tune": str(args.tune)}, base=Path.cwd(), index=0)
        controller, tuned = spec.kind, spec.parameters()
        if controller == PARAMETER_KIND and args.config is None:
            raise ConfigError(
                f"--tune {args.tune}: its gains are parameters of its study's FMUs, not a built-in design: "
                f"give the study (--study {tune['settings'].get('study')})"
            )
    if args.config is not None and args.config.suffix.lower() == ".ssp":
        system = load_system(args.config, fmu_dir=fmu_dir)
    elif args.config is not None:
        system = load_system_or_study(args.config, fmu_dir)
    else:
        system = builtin_study(controller, fmu_dir=fmu_dir).system
    if args.config is None or args.config.suffix.lower() != ".ssp":  # an archive carries its FMUs
        prepare_fmus(fmu_dir)
    system = system.with_parameters({**tuned, **dict(parse_assignment(text) for text in args.set)})
    changes = {
        key: value
        for key, value in (
            ("step", args.step),
            ("stop", args.stop),
            ("output_interval", args.output_interval),
            ("algorithm", args.algorithm),
        )
        if value is not None
    }
    if "step" in changes and "output_interval" not in changes:
        changes["output_interval"] = max(changes["step"], system.experiment.output_interval)
    return replace(system, experiment=replace(system.experiment, **changes))


def load_system_or_study(path: Path, fmu_dir: Path | None) -> SystemDescription:
    """A TOML file's system: a study's (its [tune] and [campaign] tables set aside), or a
    system description's without [signals] (it runs, but has no metrics)."""
    from orchestrator.cosim.system import read_toml
    from orchestrator.study import load_study

    if "signals" in read_toml(path):
        return load_study(path, fmu_dir).system
    return load_system(path, fmu_dir=fmu_dir)


def prepare_fmus(fmu_dir: Path | None) -> None:
    """Build what is missing or stale in the default folder (ours); in a folder the user names,
    only warn about FMUs of ours built from other sources."""
    from fmus.build import ensure_built, stale_fmus

    if fmu_dir is None:
        missing = stale_fmus(default_fmu_dir())
        if missing:
            print(
                f"orchestrator: building {', '.join(missing)} into {default_fmu_dir().resolve()} (missing or "
                f"built from other sources; --fmu-dir names another folder)",
                file=sys.stderr,
            )
        ensure_built(default_fmu_dir())
        return
    from fmus.native_build import built_natively, is_native

    stale = [
        name
        for name in stale_fmus(fmu_dir)
        if (Path(fmu_dir) / f"{name}.fmu").is_file() and not is_native(Path(fmu_dir) / f"{name}.fmu", name)
    ]  # native FMUs of these sources are current
    if stale:
        native = " --native" if any(built_natively(Path(fmu_dir) / f"{name}.fmu") for name in stale) else ""
        print(
            f"orchestrator: warning: {', '.join(stale)} in {fmu_dir} were built from other sources than "
            f"these; `orchestrator build{native} --out {fmu_dir}` rebuilds them",
            file=sys.stderr,
        )


def parse_assignment(text: str) -> tuple[str, object]:
    """'component.param=value' -> ('component.param', value as bool, int, float or str)."""
    key, equals, raw = text.partition("=")
    if not equals or "." not in key or not key.strip():
        raise ConfigError(f"--set {text!r} must be written component.parameter=value")
    raw = raw.strip()
    value: object
    if raw.lower() in ("true", "false"):
        value = raw.lower() == "true"
    else:
        for kind in (int, float):
            try:
                value = kind(raw)
                break
            except ValueError:
                continue
        else:
            value = raw
    return key.strip(), value


def _build(args: argparse.Namespace) -> int:
    if args.fmi == 3 and not args.native:
        raise ConfigError("--fmi 3 needs --native (the pythonfmu FMUs are FMI 2.0)")
    if args.native:
        from fmus.native_build import DEFAULT_OUT, DEFAULT_OUT3, BuildError
        from fmus.native_build import build_all as build_native

        try:
            build = build_native(args.out or (DEFAULT_OUT3 if args.fmi == 3 else DEFAULT_OUT), fmi=args.fmi)
        except BuildError as error:
            raise ConfigError(str(error)) from None
        for path in build.fmus.values():
            print(f"built {path}")
        print(build.summary())
        return 0
    from fmus.build import build_all

    for path in build_all(args.out or default_fmu_dir()).values():
        print(f"built {path}")
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from orchestrator.cosim.master import CoSimulation
    from orchestrator.outputs import write_run
    from tuning import sampled

    system = load_system_from_args(args)
    with CoSimulation(system, stepper=args.stepper) as cosim:  # checks the roles against the FMUs
        result = cosim.run()
        verification = _verify(cosim, system, result) if args.verify and result.ok else None
    # A certified loop above its max_stable_step: one line, once the FMUs have accepted the design
    # (their checks bound it: a gain of 1e300 would hold the sampled model's search for hours).
    sampled.warn_for_system(system)
    extra = {"verification": verification} if verification is not None else None
    _, metrics, written = write_run(args.out, result, system, extra, figures=not args.no_figures)
    if not result.ok:
        print(f"co-simulation {result.describe()}", file=sys.stderr)
        print(f"wrote {', '.join(str(p) for p in written)} (samples up to the failure)")
        return 1
    print(
        f"co-simulation {result.describe()} in {result.wall_time_s:.2f} s "
        f"({system.experiment.algorithm}, step {system.experiment.step:g})"
    )
    if system.roles is None or metrics is None:
        print(f"no metrics or figures: {system.source} names no roles (a study's [signals] table)")
    else:
        print(f"tracking metrics (e = {system.roles.reference} - {system.roles.output}):")
        print(metrics.table())
    if verification is not None:
        print(
            f"verify against solve_ivp (LSODA, rtol 1e-10): max |y - y_ref| for t >= 1 s = "
            f"{verification['max_abs_y_error']:.3g} at step {verification['step']:g}, "
            f"{verification['max_abs_y_error_half_step']:.3g} at step {verification['step'] / 2:g} "
            f"(ratio {verification['error_ratio']:.2f}, first order expects about 2)"
        )
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0


def _verify(cosim, system: SystemDescription, result) -> dict:
    """Max |y - y_ref| for t >= 1 s of `result` and of a rerun at half the step, against solve_ivp."""
    import numpy as np

    from orchestrator.reference import solve_reference

    if (
        sorted(system.components) != ["controller", "observer", "plant", "signals"]
        or system.components["controller"].stem != "FLController"
    ):
        raise ConfigError("--verify compares the paper loop (signals, FL controller, plant, observer) only")
    overrides = {f"{c}.{k}": v for c, values in system.parameters.items() for k, v in values.items()}
    errors = []
    for run in (result, cosim.run(experiment=replace(system.experiment, step=system.experiment.step / 2))):
        if not run.ok:
            raise RunError(f"--verify: the run at half the step failed: {run.describe()}")
        reference = solve_reference(run["time"], overrides)
        late = run["time"] >= 1.0
        output = system.roles.output if system.roles else ""
        errors.append(float(np.max(np.abs(run[output] - reference[output])[late])))
    return {
        "step": system.experiment.step,
        "max_abs_y_error": errors[0],
        "max_abs_y_error_half_step": errors[1],
        "error_ratio": errors[0] / errors[1] if errors[1] > 0 else float("inf"),
        "reference": "solve_ivp LSODA",
    }


def _tune(args: argparse.Namespace) -> int:
    import os

    from orchestrator.requirements import parse_require
    from orchestrator.tune import Progress, TuneSettings, run_tune

    required = dict(parse_require(text) for text in args.require)
    overrides: dict[str, Any] = {
        key: value
        for key, value in (
            ("controller", args.controller),
            ("optimizer", args.optimizer),
            ("population", args.wolves),
            ("iterations", args.iterations),
            ("workers", args.workers),
            ("seed", args.seed),
            ("step", args.step),
            ("space", args.space),
            ("objectives", args.objectives),
            ("requirements", required or None),
        )
        if value is not None
    }
    # the flags given (a config's own population = "30" is named as the config's)
    flags = {k: "--wolves" if k == "population" else f"--{k}" for k in overrides if k != "requirements"}
    overrides.setdefault("workers", len(os.sched_getaffinity(0)))
    with _flag_names("tune", flags):
        if args.study:
            from orchestrator.study import load_study

            prepare_fmus(args.fmu_dir)  # the study's gains are checked against its FMUs
            settings = TuneSettings.from_study(load_study(args.study, args.fmu_dir), **overrides)
        elif args.config:
            settings = TuneSettings.from_toml(args.config, **overrides)
        else:
            settings = TuneSettings(**overrides)
    prepare_fmus(args.fmu_dir)
    reduced = (
        "" if (settings.population, settings.iterations) == (30, 50) else " (a reduced budget: the paper's is 30 x 50)"
    )
    header = (
        f"tuning {', '.join(settings.bounds)} of the {settings.controller} design"
        f"{f' on {settings.study}' if settings.study else ''} with {settings.optimizer}: "
        f"{settings.population} x {settings.iterations} evaluations{reduced} at step {settings.step:g} over "
        f"{settings.stop:g} s on {settings.workers} worker(s), seed {settings.seed}"
    )
    driver = None
    if settings.objectives:  # a front's tune (orchestrator.front)
        from orchestrator.front import run_front

        driver = run_front
    try:
        result = run_tune(
            settings,
            args.out,
            fmu_dir=args.fmu_dir,
            resume=args.resume,
            progress=Progress(settings, header=header),
            figures=not args.no_figures,
            stepper=args.stepper,
            driver=driver,
        )
    except KeyboardInterrupt:
        return _interrupted(args, "checkpoint.json", "the last finished iteration is checkpointed in")
    for line in tune_summary(result, settings):
        print(line)
    figures = "" if args.no_figures else ", convergence.png, gains.png"
    files = f"convergence.csv, evaluations.csv{figures}"
    if settings.objectives:  # a front (orchestrator.front): its chosen design is best/
        files = f"front.csv, hypervolume.csv, evaluations.csv{'' if args.no_figures else ', front.png'}"
    print(
        f"wrote {args.out / 'tune.json'}, {files} and "
        f"{args.out / 'best'}/ (the {'chosen' if settings.objectives else 'best'} design at step "
        f"{settings.fine_step:g})"
    )
    return 0


def tune_summary(result, settings) -> list[str]:
    """The closing lines of a tune: the design and its J, where it sits (effective observer gains,
    closed-loop poles, gains at a bound, with a warning), and the requirements' verdict."""
    best = ", ".join(f"{k} = {v:.6g}" for k, v in result.best.items())
    verdict = {True: "robustly stable", False: "NOT certified robust", None: "not applicable"}[
        result.certificate["robust"]
    ]
    scope = result.certificate.get("scope")
    verdict += f" ({scope})" if scope else ""
    lines = [
        f"{'chosen' if settings.objectives else 'best'} {best}: J = {result.J:.6g} at step "
        f"{(settings.fidelity or (settings.step,))[-1]:g}, J = {result.fine_step.J:.6g} at step "
        f"{settings.fine_step:g}; {result.nfev} evaluations in {result.wall_time_s:.1f} s "
        f"({result.evaluations_per_s or 0.0:.1f}/s), {result.pruning.runs_pruned} runs pruned "
        f"(~{result.pruning.wall_time_saved_s_estimate:.0f} s saved); Kharitonov: {verdict}"
    ]
    where = []
    if result.space.name == "effective":
        where.append("searched " + ", ".join(f"{k} = {v:.6g}" for k, v in result.space.best.items()))
    if result.observer:
        observer = result.observer
        l3 = f", l3 = {observer.l3:.6g}" if observer.l3 is not None else ""
        where.append(f"observer l1 = {observer.l1:.6g}, l2 = {observer.l2:.6g}{l3} ({observer.scaling} scaling)")
    if result.poles:
        where.append("closed-loop poles at the nominal equilibrium " + ", ".join(_pole(p) for p in result.poles))
    if where:
        lines.append("; ".join(where))
    for entry in result.at_bounds:
        lines.append(
            f"warning: {entry.name} = {entry.value:.6g} is within 1 % of its {entry.bound} bound "
            f"{entry.limit:g} (tune.bounds.{entry.name} = {list(result.space.bounds[entry.name])}): "
            f"the optimum may lie outside the box; consider widening it"
        )
    if result.requirements:
        lines.append(requirements_verdict(result, settings))
    if (result.certificate.get("sampled") or {}).get("warning"):
        lines.append(result.certificate["sampled"]["warning"])  # the tuning step above max_stable_step
    return lines


def _pole(pole: list[float]) -> str:
    re_, im = pole
    return f"{re_:.4g}" if im == 0 else f"{re_:.4g}{im:+.4g}j"


def requirements_verdict(result, settings) -> str:
    """One line: met or not, at the fine step, over the tune's scenarios; when no design met
    them, the requirement violated least."""
    scenarios = len(settings.plant_scenarios()) or 1
    how = "mean" if settings.robust == "mean" else "worst"
    over = (
        "the nominal plant" if scenarios == 1 and settings.robust == "nominal" else f"{how} over {scenarios} scenarios"
    )
    figures = ", ".join(
        f"{metric} {r.fine_step:.4g} {'<=' if r.met else '>'} {r.limit:g}" for metric, r in result.requirements.items()
    )
    if result.feasible:
        return f"requirements met at step {settings.fine_step:g} ({over}): {figures}"
    if result.violation > 0:
        violated = {
            m: (r.tuning_step - r.limit) / (abs(r.limit) or 1.0)
            for m, r in result.requirements.items()
            if not r.tuning_step <= r.limit
        }
        least = min(violated, key=lambda m: violated[m]) if violated else next(iter(result.requirements))
        return (
            f"requirements NOT met: no feasible design found ({over}); the least violated is {least}; "
            f"the least-violating design is recorded: {figures} at step {settings.fine_step:g}"
        )
    return (
        f"requirements NOT met at step {settings.fine_step:g} ({over}), though met at the tuning step "
        f"{settings.step:g}: {figures}"
    )


@contextlib.contextmanager
def _flag_names(table: str, flags: dict[str, str]):
    """Name the flag a refused value came from (`--wolves 0 ...`), not the settings key
    (`tune.population = 0 ...`) nor the config file the flag overrode: `flags` are the keys
    of `table` given on the command line, and a refusal carries the setting it refuses."""
    try:
        yield
    except ConfigError as error:
        flag = {f"{table}.{key}": flag for key, flag in flags.items()}.get(error.setting or "")
        if flag is None:
            raise
        raise error.given_as(flag) from None


def _campaign(args: argparse.Namespace) -> int:
    from orchestrator.campaign import CampaignSettings, run_campaign

    overrides = {
        key: value
        for key, value in (("runs", args.runs), ("sampler", args.sampler), ("seed", args.seed))
        if value is not None
    }
    if args.cases:
        from orchestrator.cases import read_cases

        overrides["cases"] = read_cases(args.cases)
        overrides.setdefault("sampler", "cases")
        overrides.setdefault("runs", len(overrides["cases"]))
    study = None
    if args.study:
        from orchestrator.study import load_study, study_kind

        prepare_fmus(args.fmu_dir)
        study = load_study(args.study, args.fmu_dir)
    if args.tune:
        from orchestrator.controllers import DEFAULT_CONTROLLERS, ControllerSpec, tune_labels

        tuned = [
            ControllerSpec.from_dict({"name": label, "tune": str(path.resolve())}, Path.cwd(), k)
            for k, (path, label) in enumerate(zip(args.tune, tune_labels(args.tune), strict=True))
        ]
        defaults = [c for c in DEFAULT_CONTROLLERS if study is None or c.kind == study_kind(study)]
        overrides["controllers"] = (*tuned, *defaults)
    with _flag_names("campaign", {k: f"--{k}" for k in overrides if k != "controllers"}):
        if study is not None:
            settings = CampaignSettings.from_study(study, **overrides)
        elif args.config:
            settings = CampaignSettings.from_toml(args.config, **overrides)
        else:
            settings = CampaignSettings(**overrides)
    if args.tune and not settings.requirements:  # the tunes' requirements, by default
        settings = replace(settings, requirements=tune_requirements(args.tune))
    prepare_fmus(args.fmu_dir)
    workers = len(os.sched_getaffinity(0)) if args.workers is None else args.workers  # run_campaign checks it
    worst = _worst_settings(args)
    if worst is not None:
        return _worst(args, settings, worst, workers)
    engine = f"Dask at {args.scheduler}" if args.scheduler else f"{workers} local worker(s)"
    header = (
        f"campaign {settings.campaign_id}: {settings.n_draws} {settings.sampler} draw"
        f"{'s' if settings.n_draws != 1 else ''} of "
        f"{', '.join(settings.ranges)} x {len(settings.controllers)} controllers "
        f"({', '.join(c.name for c in settings.controllers)}), {settings.stop:g} s at step {settings.step:g}, "
        f"on {engine}"
    )
    try:
        summary = run_campaign(
            settings,
            args.out,
            fmu_dir=args.fmu_dir,
            workers=workers,
            scheduler=args.scheduler,
            resume=args.resume,
            worker_wait=args.worker_wait,
            header=header,
            stepper=args.stepper,
            traces_csv=args.traces_csv,
        )
    except KeyboardInterrupt:
        return _interrupted(args, "campaign.sqlite", "finished runs are stored in")
    for line in campaign_summary(summary):
        print(line)
    report = None if args.no_report else _write_report(args.out)
    traces = "traces.parquet" + (", traces/" if args.traces_csv else "")
    print(f"wrote {args.out / 'campaign.sqlite'}, runs.csv, summary.json, {traces}" + (f", {report}" if report else ""))
    return 0


def campaign_summary(summary: dict) -> list[str]:
    """The closing lines of a campaign: per controller its runs, failures and mean figures, the
    share of runs meeting each requirement, each share with its exact interval."""
    from analysis.metrics import interval_text

    lines = []
    for name, entry in summary["controllers"].items():
        m = entry["metrics"]
        # The figures that tell controllers apart (max |e| over the whole horizon is the start-up error).
        figures = ", ".join(
            f"{key} {m[key]['mean']:.4g} +- {m[key]['std']:.2g}"
            for key in ("rmse_after_2s", "max_abs_e_after_2s", "control_energy", "peak_abs_u")
            if key in m
        )
        failed = f"{entry['failed']} failed ({interval_text(*entry['failed_share_ci'])})"
        lines.append(f"{name}: {entry['runs']} runs, {failed}; mean {figures}")
    for metric, record in summary.get("requirements", {}).items():
        shares = ", ".join(
            f"{name} {share:.0%} ({interval_text(*record['share_met_ci'][name])})"
            for name, share in record["share_met"].items()
        )
        lines.append(f"requirement {metric} <= {record['limit']:g}: met by {shares} of the runs")
    if any(entry["runs"] for entry in summary["controllers"].values()):
        lines.append(f"(in brackets: each share's exact {summary['confidence']:.0%} interval)")
    return lines


def _worst_settings(args: argparse.Namespace):
    """The --worst search's settings (None without --worst); its other flags only with it."""
    from orchestrator.worst import WorstSettings

    given = {k: getattr(args, k) for k in ("optimizer", "population", "iterations") if getattr(args, k) is not None}
    if args.worst is None:
        flag = next((f"--{k}" for k in given), "--falsify" if args.falsify else None)
        if flag:
            raise ConfigError(f"{flag} applies only with --worst METRIC")
        return None
    if args.scheduler:
        raise ConfigError("--worst runs on local workers: leave out --scheduler")
    return WorstSettings(args.worst, falsify=args.falsify, **given)


def _worst(args: argparse.Namespace, settings, worst, workers: int) -> int:
    """`campaign --worst`: the search, its summary per controller, and the report when there is one."""
    from orchestrator.worst import CASES_FILE, WORST_JSON, run_worst, summary_lines

    header = (
        f"worst plant of {worst.metric} over {', '.join(settings.ranges)} for {len(settings.controllers)} "
        f"controllers ({', '.join(c.name for c in settings.controllers)}): {worst.optimizer}, {worst.population} "
        f"points x {worst.iterations} iterations, seed {settings.seed}, on {workers} local worker(s)"
    )
    try:
        record = run_worst(
            settings,
            worst,
            args.out,
            fmu_dir=args.fmu_dir,
            workers=workers,
            resume=args.resume,
            header=header,
            stepper=args.stepper,
        )
    except KeyboardInterrupt:
        return _interrupted(args, "worst", "finished iterations are stored in")
    for line in summary_lines(record):
        print(line)
    report = None if args.no_report or not (args.out / "report.html").exists() else _write_report(args.out)
    print(f"wrote {args.out / WORST_JSON}, {CASES_FILE}" + (f", {report}" if report else ""))
    return 0


def _interrupted(args: argparse.Namespace, store: str, stored: str) -> int:
    """Ctrl-C in a tune or campaign: where its finished work is, and how to go on; or that
    nothing was stored yet (interrupted before its first result)."""
    path = args.out / store
    if path.exists():
        print(f"orchestrator {args.name}: interrupted; {stored} {path}, continue with --resume", file=sys.stderr)
    else:
        print(f"orchestrator {args.name}: interrupted before anything was stored; nothing to resume", file=sys.stderr)
    return 130


def tune_requirements(paths: list[Path]) -> dict[str, float]:
    """The requirements (metric -> limit) of the tunes in `paths`, the first tune's limit where
    two name the same metric; a file that cannot be read adds none (the controller spec names it)."""
    limits: dict[str, float] = {}
    for path in paths:
        try:
            records = json.loads(Path(path).read_text()).get("requirements") or {}
            for metric, record in records.items():
                limits.setdefault(metric, record["limit"])
        except (OSError, json.JSONDecodeError, AttributeError, KeyError, TypeError):
            continue
    return limits


def _write_report(folder: Path):
    try:
        from analysis.report import write_report
    except ImportError:  # the report module is optional for a campaign to finish
        return None
    return write_report(folder)


def _report(args: argparse.Namespace) -> int:
    from analysis.report import load_campaign

    if not (args.dir / "campaign.sqlite").exists():
        raise ConfigError(f"{args.dir}: no campaign.sqlite (run `orchestrator campaign --out {args.dir}` first)")
    campaign = load_campaign(args.dir)
    if not campaign.runs:
        unreadable = [note for note in campaign.notes if note.startswith("campaign.sqlite could not be read")]
        raise ConfigError(
            f"{args.dir}: {unreadable[0].partition(';')[0]} and there is no runs.csv: nothing to report"
            if unreadable
            else f"{args.dir}: the campaign holds no runs yet: nothing to report"
        )
    print(f"wrote {_write_report(args.dir)}")
    return 0


def _export_ssp(args: argparse.Namespace) -> int:
    from orchestrator.interop.ssp_export import export_ssp

    system = load_system_from_args(args)
    path = export_ssp(system, args.out)
    print(
        f"wrote {path} ({len(system.components)} components, {len(system.connections)} connections, "
        f"step {system.experiment.step:g}, stop {system.experiment.stop:g})"
    )
    return 0


def _export_fmu(args: argparse.Namespace) -> int:
    from orchestrator.interop.container import export_closed_loop_fmu

    system = load_system_from_args(args)
    if system.roles is None:  # an SSP archive carries no roles: the built-in study's of --controller
        from dataclasses import replace

        from orchestrator.systems import builtin_system

        system = replace(system, roles=builtin_system(args.controller or "fl").roles)
    path = export_closed_loop_fmu(system, args.out)
    print(
        f"wrote {path} ({', '.join(system.components)} inside; fixed internal step {system.experiment.step:g}: "
        f"a communication step must be a whole multiple of it)"
    )
    return 0


def _host_env(args: argparse.Namespace) -> int:
    from orchestrator.interop.host_env import host_environment, shell_exports

    variables = host_environment()
    command = args.host_command[1:] if args.host_command[:1] == ["--"] else args.host_command
    if not command:
        print(shell_exports(variables), end="")
        return 0
    sys.stdout.flush()
    try:
        os.execvpe(command[0], command, {**os.environ, **variables})
    except OSError as error:
        raise ConfigError(f"cannot run {command[0]!r}: {error.strerror}") from None


def _bench(args: argparse.Namespace) -> int:
    from fmus import native_build
    from orchestrator.bench import (
        extra_table,
        run_bench,
        run_campaign_bench,
        run_certificate_bench,
        run_fidelity_bench,
        run_front_bench,
        run_native_bench,
        run_optimizer_bench,
        run_overhead_bench,
        run_tune_bench,
    )

    if args.fmu_dir != default_fmu_dir() and not args.fmu_dir.is_dir():  # the default folder is built when missing
        raise ConfigError(
            f"--fmu-dir {args.fmu_dir}: no such folder (`orchestrator build --out {args.fmu_dir}` builds FMUs there)"
        )
    stepper = args.stepper  # the tune's and the campaign's runs (the master's own rows time both steppers)
    report = run_bench(fmu_dir=args.fmu_dir, repeats=args.repeats, stop=args.stop, native_dir=args.native_dir)
    if not args.json:
        print(report["table"], flush=True)
    if "tune" not in args.skip:
        report.update(
            run_tune_bench(
                args.fmu_dir, iterations=args.tune_iterations, naive_evaluations=args.naive_evaluations, stepper=stepper
            )
        )
    if "campaign" not in args.skip:
        report.update(run_campaign_bench(args.fmu_dir, stepper=stepper))
    if "native" not in args.skip:
        report.update(run_native_bench(args.fmu_dir, args.native_dir or native_build.DEFAULT_OUT, stepper=stepper))
    if "overhead" not in args.skip:  # after the native rows: its medians of the same figures replace theirs
        native_dir = args.native_dir or native_build.DEFAULT_OUT
        report.update(run_overhead_bench(native_dir, repeats=args.overhead_repeats, long=args.long, stepper=stepper))
    if "optimizers" not in args.skip:
        report.update(run_optimizer_bench(args.native_dir or native_build.DEFAULT_OUT, stepper=stepper))
    if "certificate" not in args.skip:
        report.update(run_certificate_bench())
    if args.long:  # issue 28's done-when rows
        report.update(run_front_bench(args.native_dir or native_build.DEFAULT_OUT))
        report.update(run_fidelity_bench(args.native_dir or native_build.DEFAULT_OUT, stepper=stepper))
    extra = extra_table(report)
    report["table"] += "\n" + extra if extra else ""
    if args.json:
        from orchestrator.outputs import dumps

        print(dumps(report, indent=2))
        if "gwo_comparison_skipped" in report:
            print(report["gwo_comparison_skipped"], file=sys.stderr)
    elif extra:
        print(extra)
    return 0


def console() -> None:
    """The console entry point: run main, and end the process without interpreter finalization
    (pythonfmu 0.7.0's library may corrupt the heap at exit after all results were written:
    fmus.compat.exit_without_finalization), so the exit status stays the command's."""
    code = main()
    import gc

    from fmus.compat import exit_without_finalization

    gc.collect()  # release what finalizers must (multiprocessing semaphores) before skipping teardown
    exit_without_finalization(code)


if __name__ == "__main__":
    console()
