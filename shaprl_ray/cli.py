"""The ``shaprl`` command line: one entry point, one subcommand per stage of the study.

Every subcommand is a function ``cmd_<name>(args) -> int`` registered in :func:`build_parser`.
User errors (:class:`ShaprlError`, bad arguments) print one line on stderr and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shaprl_ray.common import ShaprlError
from shaprl_ray.targets import TARGETS


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit status 2, like every other user error
        self.exit(2, f"{self.prog}: error: {message}\n")


def cmd_demo(args: argparse.Namespace) -> int:
    from shaprl_ray.demo import main_job

    main_job(study=args.study, out=args.out, seed=args.seed)
    return 0


def cmd_transfer(args: argparse.Namespace) -> int:
    from shaprl_ray.demo import transfer_demo

    transfer_demo(task=args.task, steps=args.steps, episodes=args.episodes, seed=args.seed)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from shaprl_ray.study import load_study

    study = load_study(args.study)  # before importing torch and Ray: a bad file fails fast
    from shaprl_ray.sweep import sweep

    progress = args.progress or ("log" if args.address else "bar")
    summary = sweep(
        study,
        args.out,
        max_concurrent=args.max_concurrent,
        address=args.address,
        storage=args.storage,
        progress=progress,
        retry_failed=args.retry_failed,
    )
    print(f"shaprl sweep: {args.out}: {summary.line()}")
    return 0 if summary.missing == 0 else 1


def cmd_import(args: argparse.Namespace) -> int:
    from shaprl_ray.importers import import_shap_rlrobo

    parts = import_shap_rlrobo(args.folder, args.out)
    print(f"wrote {len(parts)} part(s) under {args.out}/results")
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from shaprl_ray.analysis import AnalysisOptions, run_analysis

    options = AnalysisOptions(
        target=args.target,
        seed=args.seed,
        folds=args.folds,
        n_boot=args.bootstrap,
        scopes=tuple(args.scopes.split(",")),
    )
    summary = run_analysis(args.dataset, args.out, options)
    print(f"{len(summary['surrogates'])} surrogate(s); report: {args.out}/report.html")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from shaprl_ray.report import render_report

    render_report(args.dir)
    print(f"report: {args.dir}/report.html")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from shaprl_ray.validate import REPORT_MD, run_validation

    contexts = args.contexts.split(",") if args.contexts else None
    scopes = args.scopes.split(",") if args.scopes else None
    progress = args.progress or ("log" if args.address else "bar")
    run_validation(
        args.analysis,
        args.out,
        seeds=args.seeds,
        random_configs=args.random,
        train_steps=args.train_steps,
        eval_episodes=args.eval_episodes,
        target=args.target,
        scopes=scopes,
        contexts=contexts,
        seed=args.seed,
        max_concurrent=args.max_concurrent,
        address=args.address,
        progress=progress,
    )
    print((Path(args.out) / REPORT_MD).read_text())
    print(f"shaprl validate: report in {Path(args.out) / REPORT_MD}")
    return 0


def cmd_sensitivity(args: argparse.Namespace) -> int:
    import json

    from shaprl_ray.sensitivity import load_model, policy_sensitivity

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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="shaprl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    demo = sub.add_parser("demo", help="the main job: sweep a study on a local Ray, analyse it, write the report")
    demo.add_argument("--study", default="smoke", help="preset or study file (default: %(default)s)")
    demo.add_argument("--out", default="runs/demo", help="output folder (default: %(default)s)")
    demo.add_argument("--seed", type=int, default=0, help="analysis seed")
    demo.set_defaults(func=cmd_demo)

    transfer = sub.add_parser("transfer", help="train PPO in each engine and evaluate it in both")
    transfer.add_argument("--task", default="InvertedPendulum", help="task name (default: %(default)s)")
    transfer.add_argument("--steps", type=int, default=20_000, help="training steps per engine (default: %(default)s)")
    transfer.add_argument(
        "--episodes", type=int, default=10, help="evaluation episodes per engine (default: %(default)s)"
    )
    transfer.add_argument("--seed", type=int, default=0)
    transfer.set_defaults(func=cmd_transfer)

    imp = sub.add_parser("import", help="translate another study's published results into a dataset")
    imp.add_argument("source", choices=["shap-rlrobo"], help="kind of the published results")
    imp.add_argument("folder", help="folder of the published files (shap-rlrobo: the data set or its exp3/)")
    imp.add_argument("--out", required=True, help="dataset folder to write (Parquet under <out>/results/)")
    imp.set_defaults(func=cmd_import)

    analyze = sub.add_parser("analyze", help="fit, validate and explain surrogates of a dataset; write a report")
    analyze.add_argument("dataset", help="dataset folder (or its results/ folder, or one Parquet file)")
    analyze.add_argument("--out", required=True, help="analysis folder to write")
    analyze.add_argument(
        "--target", default="gap", choices=list(TARGETS), help="what the surrogate predicts (default: %(default)s)"
    )
    analyze.add_argument("--seed", type=int, default=0)
    analyze.add_argument("--folds", type=int, default=5, help="cross-validation folds (default: %(default)s)")
    analyze.add_argument("--bootstrap", type=int, default=200, help="bootstrap replicates (default: %(default)s)")
    analyze.add_argument(
        "--scopes",
        default="pooled,algorithm,task_direction",
        help="comma-separated scope kinds to fit (default: %(default)s)",
    )
    analyze.set_defaults(func=cmd_analyze)

    report = sub.add_parser("report", help="re-render report.html and figures of an analysis folder")
    report.add_argument("dir", help="analysis folder written by `shaprl analyze`")
    report.set_defaults(func=cmd_report)

    sweep = sub.add_parser("sweep", help="train a study's policies with Ray Tune (resumes where it stopped)")
    sweep.add_argument("--study", required=True, help="preset (paper, small, smoke) or a .toml/.yaml study file")
    sweep.add_argument("--out", required=True, help="output folder or URI (s3://...); rerun to resume")
    sweep.add_argument("--max-concurrent", type=int, default=None, help="cap on trials at once (default: all CPUs)")
    sweep.add_argument("--address", default=None, help="Ray cluster address (default: an embedded local Ray)")
    sweep.add_argument("--storage", default=None, help="Tune storage path or URI (default: OUT/tune)")
    sweep.add_argument("--retry-failed", action="store_true", help="retrain trials whose row says failed")
    sweep.add_argument(
        "--progress", choices=("bar", "log", "off"), default=None, help="default: bar locally, log on a cluster"
    )
    sweep.set_defaults(func=cmd_sweep)

    val = sub.add_parser("validate", help="train an analysis's selected configurations and random controls for real")
    val.add_argument("analysis", help="analysis folder (holds summary.json)")
    val.add_argument("--out", required=True, help="output folder for the validation trials and report")
    val.add_argument("--seeds", type=int, default=3, help="fresh seeds K per configuration (default: %(default)s)")
    val.add_argument("--random", type=int, default=10, help="random control configurations R per algorithm and context")
    val.add_argument("--train-steps", type=int, help="training budget (default: the analysed study's)")
    val.add_argument("--eval-episodes", type=int, help="evaluation episodes (default: the analysed study's)")
    val.add_argument("--target", choices=list(TARGETS), help="default: the analysis's target")
    val.add_argument("--scopes", help="comma-separated selection scopes, e.g. pooled,SAC (default: all)")
    val.add_argument("--contexts", help="comma-separated task/direction, e.g. Hopper/mj2pb (default: all)")
    val.add_argument("--seed", type=int, default=0, help="seed of the fresh training seeds and random controls")
    val.add_argument("--max-concurrent", type=int, help="cap on trials at once")
    val.add_argument("--address", help="Ray cluster address (default: an embedded local Ray)")
    val.add_argument("--progress", choices=["bar", "log", "off"], help="default: bar locally, log on a cluster")
    val.set_defaults(func=cmd_validate)

    sens = sub.add_parser("sensitivity", help="S(theta): finite-difference physics sensitivity of a saved model")
    sens.add_argument("model", help="SB3 model zip (a study with save_models = true writes them)")
    sens.add_argument("--task", required=True, help="task the model was trained on")
    sens.add_argument("--engine", required=True, choices=["mujoco", "pybullet"], help="source engine (its physics)")
    sens.add_argument("--algorithm", choices=["PPO", "A2C", "DDPG", "SAC"], help="default: read from the zip")
    sens.add_argument("--episodes", type=int, default=10, help="evaluation episodes per perturbed physics")
    sens.add_argument("--delta", type=float, default=0.05, help="relative perturbation (default: %(default)s)")
    sens.add_argument("--seed", type=int, default=0, help="first evaluation seed")
    sens.add_argument("--json", action="store_true", help="also print the result as JSON")
    sens.set_defaults(func=cmd_sensitivity)

    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ShaprlError, ValueError) as exc:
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
