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
from typing import Any

from shaprl_ray.analysis import options as analysis_options
from shaprl_ray.analysis import sizing_options
from shaprl_ray.analysis.targets import TARGETS
from shaprl_ray.errors import ShaprlError
from shaprl_ray.vocab import ALGORITHMS, ENGINES, TASKS

PROGRESS = ("bar", "log", "off")


class _HelpFormatter(argparse.HelpFormatter):
    """argparse's help, with every option's default at the end of its line where its text names none
    (a flag, which takes no value, has none to show)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        flag = action.nargs == 0
        if flag or not action.option_strings or action.default in (None, argparse.SUPPRESS) or "default" in text:
            return action.help
        return f"{text} (default: %(default)s)".lstrip()


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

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


def cmd_plan(args: argparse.Namespace) -> int:
    from shaprl_ray.study.cost import estimate, plan_table
    from shaprl_ray.study.study import load_study

    study = load_study(args.study)
    print(plan_table(study, estimate(study), estimate(study, cores=args.cores) if args.cores else None))
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from shaprl_ray.study.study import load_study

    study = load_study(args.study)  # before Ray starts and torch loads: a bad file fails fast
    from shaprl_ray.training.sweep import RunOptions, sweep

    run = RunOptions(
        max_concurrent=args.max_concurrent,
        max_attempts=args.max_attempts,
        address=args.address,
        storage=args.storage,
        progress=_progress(args),
    )
    summary = sweep(study, args.out, run, retry_failed=args.retry_failed, retry_lost=args.retry_lost)
    print(f"shaprl sweep: {args.out}: {summary.line()}")
    return 0 if summary.missing == 0 and summary.lost == 0 else 1


def cmd_import(args: argparse.Namespace) -> int:
    from shaprl_ray.store.importers import import_shap_rlrobo

    parts = import_shap_rlrobo(args.folder, args.out)
    print(f"wrote {len(parts)} part(s) under {args.out}/results")
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from shaprl_ray.analysis.pipeline import run_analysis
    from shaprl_ray.report.page import render_report

    dataset = args.dataset[0] if len(args.dataset) == 1 else args.dataset
    summary = run_analysis(dataset, args.out, analysis_options.from_args(args))
    print(f"{len(summary.surrogates)} surrogate(s); report: {render_report(summary, args.out)}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from shaprl_ray.report.page import rerender

    print(f"report: {rerender(args.dir, validation=args.validation)}")
    return 0


def cmd_size(args: argparse.Namespace) -> int:
    from shaprl_ray.analysis.sizing import size_dataset
    from shaprl_ray.analysis.sizing_answer import describe, write_record

    record = size_dataset(args.dataset, sizing_options.from_args(args))
    print(describe(record))
    print(f"written to {write_record(record, args.out)}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from shaprl_ray.validation.output import write_markdown
    from shaprl_ray.validation.run import run_validation

    report = run_validation(
        args.analysis,
        args.out,
        dataset=args.dataset,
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
    page = write_markdown(args.out)
    print(page.read_text())
    if not report.complete:
        print(f"shaprl validate: {len(report.missing_trials)} planned trial(s) have no row; rerun", file=sys.stderr)
        return 1
    print(f"shaprl validate: report in {page}")
    return 0


def _deltas(text: str) -> list[float]:
    try:
        return [float(d) for d in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def cmd_sensitivity(args: argparse.Namespace) -> int:
    from shaprl_ray.training.policy_sensitivity import load_model, policy_returns, step_sweep, study_row_of_model
    from shaprl_ray.vocab import engines_of

    task, engine, algorithm = args.task, args.engine, args.algorithm
    if args.study_dir is not None:
        row = study_row_of_model(args.model, args.study_dir)
        task, engine = task or row["task"], engine or engines_of(row["direction"])[0]
        algorithm = algorithm or row["algorithm"]
    if task is None or engine is None:
        raise ShaprlError("--task and --engine are needed unless --study-dir names the model's row")
    model = load_model(args.model, algorithm, study_dir=args.study_dir, trust=args.trust_model)
    deltas = args.deltas or [args.delta]
    results = step_sweep(policy_returns(model, task, engine, args.episodes, args.seed), deltas)
    for r in results:
        print(
            f"S(theta) = {r.norm:.3f} +- {r.norm_stderr:.3f} (debiased {r.debiased:.3f})  ({task}, {engine}, "
            f"delta {r.delta:g}, {r.episodes} episodes per physics, J0 {r.j0:.3f})"
        )
        for name, value in r.gradient.items():
            print(
                f"  dJ/d{name:9s} {value:12.3f} +- {r.stderr[name]:.3f}   "
                f"d2J/d{name}^2 {r.curvature[name]:12.3f} +- {r.curvature_stderr[name]:.3f}"
            )
    if len(results) > 1:
        norms = [r.norm for r in results]
        spread = (max(norms) - min(norms)) / max(abs(sum(norms) / len(norms)), 1e-12)
        print(f"S over deltas {', '.join(f'{d:g}' for d in deltas)}: (max - min) / mean = {spread:.3f}")
    if args.json:
        print(json.dumps([json.loads(r.to_json()) for r in results], indent=2))
    return 0


def cmd_watch(args: argparse.Namespace) -> int:
    from shaprl_ray import watch  # first: it chooses MuJoCo's offscreen OpenGL before MuJoCo loads
    from shaprl_ray.training.policy_sensitivity import load_model, study_row_of_model

    task, algorithm = args.task, args.algorithm
    if (args.model is None) == (args.best is None):
        raise ShaprlError("give MODEL or --best COLUMN (with --study-dir): one of them, not both")
    if args.best is not None:
        if args.study_dir is None:
            raise ShaprlError("--best picks among a study's models: give --study-dir")
        best, column = watch.best_row(args.study_dir, args.best), args.best.partition(":")[0]
        args.model = best["model_path"]
        print(f"shaprl watch: {best['trial_id']}, {column} {best[column]:.4g}")
    if args.study_dir is not None:
        row = study_row_of_model(args.model, args.study_dir)
        task, algorithm = task or row["task"], algorithm or row["algorithm"]
    if task is None:
        raise ShaprlError("--task is needed unless --study-dir names the model's row")
    engines = list(ENGINES) if args.engine == "both" else [args.engine]
    out = args.out or f"{Path(args.model).stem}-{args.engine}.mp4"
    model = load_model(args.model, algorithm, study_dir=args.study_dir, trust=args.trust_model)
    video = watch.watch(
        model,
        task,
        engines,
        out,
        episodes=args.episodes,
        seed=args.seed,
        max_steps=args.max_steps,
        width=args.width,
        height=args.height,
    )
    print(watch.describe(video))
    return 0


def cmd_twins(args: argparse.Namespace) -> int:
    from shaprl_ray.envs import twins_report

    return twins_report.run(args)


def _twins(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tasks", nargs="+", default=list(TASKS), metavar="TASK", help="tasks (default: every task)")
    p.add_argument("--out", default="runs/twins", help="folder for twins_datasheet.json/.md")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ppo-steps", type=int, default=None, help="PPO training steps per engine (default: 100,000)")
    p.add_argument("--fast", action="store_true", help="a smoke test: a few hundred steps of everything")
    p.add_argument("--merge", action="store_true", help="keep the other tasks of the sheet in --out (measured alike)")
    p.add_argument("--workers", type=int, default=1, help="processes measuring at once, a core each")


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
    p.add_argument(
        "dataset",
        nargs="+",
        help="dataset folder (or its results/ folder, or one Parquet file, or a URI); several are read as one "
        "(studies of two testbeds set side by side, with --pool testbed)",
    )
    p.add_argument("--out", required=True, help="analysis folder to write")
    analysis_options.add_arguments(p)


def _report(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="analysis folder written by `shaprl analyze`")
    p.add_argument("--validation", help="a `shaprl validate --out` folder: the report adds what it measured")


def _plan(p: argparse.ArgumentParser) -> None:
    p.add_argument("study", help="a preset (docs/studies.md lists them) or a .toml/.yaml study file")
    p.add_argument("--cores", type=_positive, help="also the wall time on this many cores (default: this machine's)")


def _size(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset folder (a pilot, a study, imported rows), one Parquet file, or a URI")
    sizing_options.add_arguments(p)


def _sweep(p: argparse.ArgumentParser) -> None:
    p.add_argument("--study", required=True, help="a preset (docs/studies.md lists them) or a .toml/.yaml study file")
    p.add_argument("--out", required=True, help="output folder or URI (s3://...); rerun to resume")
    p.add_argument("--max-concurrent", type=_positive, default=None, help="cap on trials at once (default: all CPUs)")
    p.add_argument("--address", default=None, help="Ray cluster address (default: an embedded local Ray)")
    p.add_argument("--storage", default=None, help="Tune storage path or URI (default: OUT/tune)")
    p.add_argument("--retry-failed", action="store_true", help="retrain trials whose row says failed")
    p.add_argument(
        "--retry-lost",
        action="store_true",
        help="give trials the infrastructure lost (status lost) a fresh allowance of attempts",
    )
    p.add_argument(
        "--max-attempts",
        type=_positive,
        default=None,
        help="starts of one trial over every run on OUT before it stays lost (default: 2 x (retries + 1))",
    )
    p.add_argument("--progress", choices=PROGRESS, default=None, help="default: bar locally, log on a cluster")


def _positive(value: str) -> int:
    number = int(value)
    if number < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {number}")
    return number


def _validate(p: argparse.ArgumentParser) -> None:
    p.add_argument("analysis", help="analysis folder (holds summary.json)")
    p.add_argument("--out", required=True, help="output folder for the validation trials and report")
    p.add_argument("--seeds", type=int, default=3, help="seeds K, the same for every configuration of a context")
    p.add_argument("--random", type=int, default=10, help="random configs R per algorithm x context")
    p.add_argument("--train-steps", type=int, help="training budget (default: the analysed study's)")
    p.add_argument("--eval-episodes", type=int, help="evaluation episodes (default: the analysed study's)")
    p.add_argument("--target", choices=list(TARGETS), help="default: the analysis's target")
    p.add_argument("--scopes", help="comma-separated selection scopes, e.g. pooled,SAC (default: all)")
    p.add_argument("--contexts", help="comma-separated task/direction, e.g. Hopper/mj2pb (default: all)")
    p.add_argument("--dataset", help="the analysed dataset (default: the one summary.json names)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fresh training seeds and random controls")
    p.add_argument("--max-concurrent", type=int, help="cap on trials at once")
    p.add_argument("--address", help="Ray cluster address (default: an embedded local Ray)")
    p.add_argument("--progress", choices=PROGRESS, help="default: bar locally, log on a cluster")


def _sensitivity(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", help="SB3 model zip (a study with save_models = true writes them under OUT/models/)")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--study-dir",
        help="the study folder that wrote the model: loaded only if its row seals these bytes with your model key",
    )
    source.add_argument("--trust-model", action="store_true", help="load a zip from anywhere (runs its pickles)")
    p.add_argument("--task", help="task the model was trained on (default: its row's)")
    p.add_argument("--engine", choices=ENGINES, help="source engine, whose physics is perturbed (default: its row's)")
    p.add_argument("--algorithm", choices=ALGORITHMS, help="default: its row's, or read from the zip")
    p.add_argument("--episodes", type=_positive, default=10, help="evaluation episodes per physics")
    step = p.add_mutually_exclusive_group()
    step.add_argument("--delta", type=float, default=0.05, help="relative perturbation (default: %(default)s)")
    step.add_argument("--deltas", type=_deltas, help="several perturbations, e.g. 0.02,0.05,0.1 (stability)")
    p.add_argument("--seed", type=int, default=0, help="first evaluation seed")
    p.add_argument("--json", action="store_true", help="also print the result as JSON")


def _watch(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "model", nargs="?", help="SB3 model zip (a study with save_models = true writes them under OUT/models/)"
    )
    p.add_argument(
        "--best",
        metavar="COLUMN",
        help="instead of MODEL, the study's policy with the highest COLUMN of its rows (COLUMN:min: the lowest, "
        "e.g. gap:min)",
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--study-dir",
        help="the study folder that wrote the model: loaded only if its row seals these bytes with your model key",
    )
    source.add_argument("--trust-model", action="store_true", help="load a zip from anywhere (runs its pickles)")
    p.add_argument("--task", help="task the policy acts in (default: its row's)")
    p.add_argument("--algorithm", choices=ALGORITHMS, help="default: its row's, or read from the zip")
    p.add_argument(
        "--engine",
        choices=[*ENGINES, "both"],
        default="both",
        help="engine to film; both: MuJoCo left, the twin right (default: %(default)s)",
    )
    p.add_argument("--out", help="video file, .mp4 or .gif (default: MODEL's stem-ENGINE.mp4 here)")
    p.add_argument("--episodes", type=int, default=1, help="episodes, one after another (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="reset seed of the first episode (default: %(default)s)")
    p.add_argument("--max-steps", type=int, default=1000, help="steps per episode at most (default: %(default)s)")
    p.add_argument("--width", type=int, default=480, help="pixels per engine (default: %(default)s)")
    p.add_argument("--height", type=int, default=480, help="pixels (default: %(default)s)")


Command = tuple[str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]

#: Every subcommand: name -> (one-line help, its arguments, its function), in the order ``--help`` lists them.
COMMANDS: dict[str, Command] = {
    "demo": ("the demo: sweep a study on a local Ray, analyse it, write the report", _demo, cmd_demo),
    "transfer": ("train PPO in each engine and evaluate it in both", _transfer, cmd_transfer),
    "import": ("translate another study's published results into a dataset", _import, cmd_import),
    "analyze": ("fit, validate and explain surrogates of a dataset; write a report", _analyze, cmd_analyze),
    "report": ("re-render report.html and figures of an analysis folder", _report, cmd_report),
    "plan": ("what a study will cost before it runs: trials, core-hours, wall time, disk, memory", _plan, cmd_plan),
    "size": ("how many configurations and seeds a question needs, from a dataset", _size, cmd_size),
    "sweep": ("train a study's policies with Ray Tune (resumes where it stopped)", _sweep, cmd_sweep),
    "validate": ("train an analysis's selected configurations and random controls for real", _validate, cmd_validate),
    "sensitivity": ("S(theta): finite-difference physics sensitivity of a saved model", _sensitivity, cmd_sensitivity),
    "twins": ("measure the PyBullet twins against MuJoCo: the twin's datasheet", _twins, cmd_twins),
    "watch": ("film a saved policy in MuJoCo, its twin, or both side by side (MP4 or GIF)", _watch, cmd_watch),
}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="shaprl", description=(__doc__ or "").splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (help_text, arguments, func) in COMMANDS.items():
        command = sub.add_parser(name, help=help_text, description=help_text)
        arguments(command)
        command.set_defaults(func=func)
    return parser


#: The arguments that name a folder or dataset, a local path or a URI.
LOCATIONS = ("out", "dataset", "storage", "folder", "study_dir", "analysis")
#: The commands whose ``--out`` is a folder they write.
WRITES_FOLDER = ("demo", "import", "analyze", "sweep", "validate", "twins")


def _without_credentials(value: str) -> str:
    """``value`` with credentials in a URI adopted into the environment, so they are never echoed."""
    if "://" in value and "@" in value:
        from shaprl_ray.store.results import adopt_credentials

        return str(adopt_credentials(value))
    return value


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        for name in LOCATIONS:
            value = getattr(args, name, None)
            if isinstance(value, list):  # several datasets: each one's credentials, as one's
                setattr(args, name, [_without_credentials(v) for v in value])
            elif isinstance(value, str):
                setattr(args, name, _without_credentials(value))
        if args.command in WRITES_FOLDER:
            from shaprl_ray.store.results import check_writable_folder

            check_writable_folder(args.out, "--out")
        return int(args.func(args) or 0)
    except ShaprlError as exc:
        print(f"shaprl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"shaprl {args.command}: interrupted", file=sys.stderr)
        return 130


#: The path arguments of each job command: every one must be absolute or a URI in a Ray job.
JOB_PATHS = {"sweep": ("out", "storage"), "validate": ("analysis", "out")}
#: Set by Ray's job supervisor in the environment of every ``ray job submit`` entrypoint (Ray's
#: ``RAY_JOB_CONFIG_JSON_ENV_VAR``; not imported, to keep Ray out of the command line's start).
RAY_JOB_ENV = "RAY_JOB_CONFIG_JSON_ENV_VAR"


def shareable_path(flag: str, value: str) -> None:
    """Refuse a relative path in a Ray job: the job's working directory is Ray's unpacked copy of
    ``--working-dir``, which Ray deletes with the job's runtime environment (and a worker node has
    another one), so a relative path would put results where nobody finds them again."""
    if "://" not in value and not value.startswith("/"):
        raise ShaprlError(
            f"{flag} {value}: a relative path in a Ray job lands in Ray's temporary copy of the working dir; "
            "give an absolute path on storage every node sees, or a URI such as s3://bucket/study"
        )


def job_main(command: str, argv: list[str]) -> int:
    """``shaprl COMMAND ARGV`` as a Ray job: attached to the cluster the job was submitted to.

    ``--address auto`` is added unless ARGV names an address; under ``ray job submit`` Ray sets
    ``RAY_ADDRESS`` in the job's environment and ``auto`` resolves to it. Path arguments must be
    absolute or URIs (:func:`shareable_path`), checked before any connection. Used by ``jobs/*.py``.
    """
    argv = list(argv)
    # Checked before anything connects: a job attaches to a cluster, whether Ray submitted it or not.
    args = build_parser().parse_args([command, *argv])  # a bad argument ends here, as in main()
    try:
        for name in JOB_PATHS.get(command, ()):
            if getattr(args, name, None) is not None:
                shareable_path(f"--{name}" if name != "analysis" else name, getattr(args, name))
    except ShaprlError as exc:
        print(f"shaprl {command}: error: {exc}", file=sys.stderr)
        return 2
    if not any(arg == "--address" or arg.startswith("--address=") for arg in argv):
        argv += ["--address", "auto"]
    return main([command, *argv])


if __name__ == "__main__":
    sys.exit(main())
