"""The ``shaprl`` command line: one entry point, one subcommand per stage of the study.

Every subcommand is a function ``cmd_<name>(args) -> int`` with its parser in :data:`COMMANDS`.
A user error (:class:`~shaprl_ray.errors.ShaprlError`, a bad argument) prints one line on stderr
and exits with status 2; any other exception is a bug and shows its traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from shaprl_ray.analysis import options as analysis_options
from shaprl_ray.analysis.targets import TARGETS
from shaprl_ray.errors import ShaprlError
from shaprl_ray.vocab import ALGORITHMS, ENGINES, TASKS

PROGRESS = ("bar", "log", "off")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]  # one line, exit 2, like every user error
        self.exit(2, f"{self.prog}: error: {message}\n")


def _progress(args: argparse.Namespace) -> str:
    """A progress bar on a terminal; log lines in a cluster job's logs."""
    return args.progress or ("log" if args.address else "bar")


def cmd_demo(args: argparse.Namespace) -> int:
    from shaprl_ray.demo import main_job

    main_job(study=args.study, out=args.out, seed=args.seed)
    return 0


def cmd_transfer(args: argparse.Namespace) -> int:
    from shaprl_ray.demo import transfer_demo

    transfer_demo(task=args.task, steps=args.steps, episodes=args.episodes, seed=args.seed)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from shaprl_ray.study.study import load_study

    study = load_study(args.study)  # before Ray starts and torch loads: a bad file fails fast
    from shaprl_ray.training.sweep import RunOptions, sweep

    run = RunOptions(
        max_concurrent=args.max_concurrent, address=args.address, storage=args.storage, progress=_progress(args)
    )
    summary = sweep(study, args.out, run, retry_failed=args.retry_failed)
    print(f"shaprl sweep: {args.out}: {summary.line()}")
    return 0 if summary.missing == 0 else 1


def cmd_import(args: argparse.Namespace) -> int:
    from shaprl_ray.store.importers import import_shap_rlrobo

    parts = import_shap_rlrobo(args.folder, args.out)
    print(f"wrote {len(parts)} part(s) under {args.out}/results")
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from shaprl_ray.analysis.pipeline import run_analysis

    summary = run_analysis(args.dataset, args.out, analysis_options.from_args(args))
    print(f"{len(summary.surrogates)} surrogate(s); report: {args.out}/report.html")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from shaprl_ray.analysis.report import rerender

    print(f"report: {rerender(args.dir)}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from shaprl_ray.closed_loop import REPORT_MD, run_validation

    run_validation(
        args.analysis,
        args.out,
        seeds=args.seeds,
        random_configs=args.random,
        train_steps=args.train_steps,
        eval_episodes=args.eval_episodes,
        target=args.target,
        scopes=args.scopes.split(",") if args.scopes else None,
        contexts=args.contexts.split(",") if args.contexts else None,
        seed=args.seed,
        max_concurrent=args.max_concurrent,
        address=args.address,
        progress=_progress(args),
    )
    print((Path(args.out) / REPORT_MD).read_text())
    print(f"shaprl validate: report in {Path(args.out) / REPORT_MD}")
    return 0


def cmd_sensitivity(args: argparse.Namespace) -> int:
    from shaprl_ray.training.sensitivity import load_model, policy_sensitivity

    model = load_model(args.model, args.algorithm)
    result = policy_sensitivity(model, args.task, args.engine, episodes=args.episodes, delta=args.delta, seed=args.seed)
    print(
        f"S(theta) = {result.norm:.3f} +- {result.norm_stderr:.3f}  ({args.task}, {args.engine}, delta {args.delta:g}, "
        f"{result.episodes} episodes per side)"
    )
    for name, value in result.gradient.items():
        print(f"  dJ/d{name:9s} {value:12.3f} +- {result.stderr[name]:.3f}")
    if args.json:
        print(json.dumps(json.loads(result.to_json()), indent=2))
    return 0


def cmd_twins(args: argparse.Namespace) -> int:
    from shaprl_ray.envs import datasheet

    return datasheet.run(args)


def _twins(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tasks", nargs="+", default=list(TASKS), metavar="TASK", help="tasks (default: all four)")
    p.add_argument("--out", default="benchmarks/results", help="folder for twins_datasheet.json/.md")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ppo-steps", type=int, default=None, help="PPO training steps per engine (default: 100,000)")
    p.add_argument("--fast", action="store_true", help="a smoke test: a few hundred steps of everything")


def _demo(p: argparse.ArgumentParser) -> None:
    p.add_argument("--study", default="smoke", help="preset or study file (default: %(default)s)")
    p.add_argument("--out", default="runs/demo", help="output folder (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="analysis seed")


def _transfer(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="InvertedPendulum", help="task name (default: %(default)s)")
    p.add_argument("--steps", type=int, default=20_000, help="training steps per engine (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per engine (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0)


def _import(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", choices=["shap-rlrobo"], help="kind of the published results")
    p.add_argument("folder", help="folder of the published files (shap-rlrobo: the data set or its exp3/)")
    p.add_argument("--out", required=True, help="dataset folder to write (Parquet under <out>/results/)")


def _analyze(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset folder (or its results/ folder, or one Parquet file, or a URI)")
    p.add_argument("--out", required=True, help="analysis folder to write")
    analysis_options.add_arguments(p)


def _report(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="analysis folder written by `shaprl analyze`")


def _sweep(p: argparse.ArgumentParser) -> None:
    p.add_argument("--study", required=True, help="preset (paper, small, smoke) or a .toml/.yaml study file")
    p.add_argument("--out", required=True, help="output folder or URI (s3://...); rerun to resume")
    p.add_argument("--max-concurrent", type=int, default=None, help="cap on trials at once (default: all CPUs)")
    p.add_argument("--address", default=None, help="Ray cluster address (default: an embedded local Ray)")
    p.add_argument("--storage", default=None, help="Tune storage path or URI (default: OUT/tune)")
    p.add_argument("--retry-failed", action="store_true", help="retrain trials whose row says failed")
    p.add_argument("--progress", choices=PROGRESS, default=None, help="default: bar locally, log on a cluster")


def _validate(p: argparse.ArgumentParser) -> None:
    p.add_argument("analysis", help="analysis folder (holds summary.json)")
    p.add_argument("--out", required=True, help="output folder for the validation trials and report")
    p.add_argument("--seeds", type=int, default=3, help="fresh seeds K per configuration (default: %(default)s)")
    p.add_argument("--random", type=int, default=10, help="random control configurations R per algorithm and context")
    p.add_argument("--train-steps", type=int, help="training budget (default: the analysed study's)")
    p.add_argument("--eval-episodes", type=int, help="evaluation episodes (default: the analysed study's)")
    p.add_argument("--target", choices=list(TARGETS), help="default: the analysis's target")
    p.add_argument("--scopes", help="comma-separated selection scopes, e.g. pooled,SAC (default: all)")
    p.add_argument("--contexts", help="comma-separated task/direction, e.g. Hopper/mj2pb (default: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fresh training seeds and random controls")
    p.add_argument("--max-concurrent", type=int, help="cap on trials at once")
    p.add_argument("--address", help="Ray cluster address (default: an embedded local Ray)")
    p.add_argument("--progress", choices=PROGRESS, help="default: bar locally, log on a cluster")


def _sensitivity(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", help="SB3 model zip (a study with save_models = true writes them)")
    p.add_argument("--task", required=True, help="task the model was trained on")
    p.add_argument("--engine", required=True, choices=ENGINES, help="source engine (its physics)")
    p.add_argument("--algorithm", choices=ALGORITHMS, help="default: read from the zip")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per perturbed physics")
    p.add_argument("--delta", type=float, default=0.05, help="relative perturbation (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="first evaluation seed")
    p.add_argument("--json", action="store_true", help="also print the result as JSON")


Command = tuple[str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]

#: Every subcommand: name -> (one-line help, its arguments, its function), in the order ``--help`` lists them.
COMMANDS: dict[str, Command] = {
    "demo": ("the main job: sweep a study on a local Ray, analyse it, write the report", _demo, cmd_demo),
    "transfer": ("train PPO in each engine and evaluate it in both", _transfer, cmd_transfer),
    "import": ("translate another study's published results into a dataset", _import, cmd_import),
    "analyze": ("fit, validate and explain surrogates of a dataset; write a report", _analyze, cmd_analyze),
    "report": ("re-render report.html and figures of an analysis folder", _report, cmd_report),
    "sweep": ("train a study's policies with Ray Tune (resumes where it stopped)", _sweep, cmd_sweep),
    "validate": ("train an analysis's selected configurations and random controls for real", _validate, cmd_validate),
    "sensitivity": ("S(theta): finite-difference physics sensitivity of a saved model", _sensitivity, cmd_sensitivity),
    "twins": ("measure the PyBullet twins against MuJoCo: the twin's datasheet", _twins, cmd_twins),
}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="shaprl", description=(__doc__ or "").splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (help_text, arguments, func) in COMMANDS.items():
        command = sub.add_parser(name, help=help_text, description=help_text)
        arguments(command)
        command.set_defaults(func=func)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ShaprlError as exc:
        print(f"shaprl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"shaprl {args.command}: interrupted", file=sys.stderr)
        return 130


def job_main(command: str, argv: list[str]) -> int:
    """``shaprl COMMAND ARGV`` as a Ray job: attached to the cluster the job was submitted to.

    ``--address auto`` is added unless ARGV names an address; under ``ray job submit`` Ray sets
    ``RAY_ADDRESS`` in the job's environment and ``auto`` resolves to it. Used by ``jobs/*.py``.
    """
    argv = list(argv)
    if not any(arg == "--address" or arg.startswith("--address=") for arg in argv):
        argv += ["--address", "auto"]
    return main([command, *argv])


if __name__ == "__main__":
    sys.exit(main())
