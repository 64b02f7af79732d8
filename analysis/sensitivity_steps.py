"""Is S(theta) stable across finite-difference step sizes? Measured on a subsample of trained policies.

    python analysis/sensitivity_steps.py [--out runs/sensitivity-steps] [--deltas 0.02,0.05,0.1]

Trains a small study with saved models (PPO and A2C, InvertedPendulum and Hopper, both
directions, 2 configurations, 1 seed, ``--train-steps`` steps; resumes where it stopped), then
measures S(theta) of every saved policy at each step size with the same episodes
(:func:`shaprl_ray.training.policy_sensitivity.step_sweep`, the models loaded through the study's own
guard), and writes ``analysis/results/sensitivity_steps.json`` and ``.md``: per policy S, its SE, the
debiased S, J_0 and the curvature at each delta; across policies the ratio of S at each delta to S
at the middle one and Spearman's rho between them. Returns of terminating tasks (Hopper) can jump
where a perturbation flips a fall, which is what this is meant to show or rule out.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy import stats

from shaprl_ray.common import markdown_table
from shaprl_ray.store.results import ResultStore, read_results
from shaprl_ray.study.study import parse_study
from shaprl_ray.training.policy_sensitivity import load_model, policy_returns, step_sweep
from shaprl_ray.training.sweep import RunOptions, sweep
from shaprl_ray.vocab import engines_of

RESULTS = Path(__file__).resolve().parent / "results"
STUDY = {
    "preset": "small",
    "name": "sensitivity-steps",
    "algorithms": ["PPO", "A2C"],
    "tasks": ["InvertedPendulum", "Hopper"],
    "directions": ["mj2pb", "pb2mj"],
    "configs": 2,
    "seeds": 1,
    "eval_episodes": 5,
    "save_models": True,
    "space": {"PPO": {"n_steps": [128, 512]}},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--out", default="runs/sensitivity-steps", help="study folder (trained if missing)")
    parser.add_argument("--deltas", default="0.02,0.05,0.1")
    parser.add_argument("--train-steps", type=int, default=20_000)
    parser.add_argument("--episodes", type=int, default=5, help="evaluation episodes per physics")
    parser.add_argument("--max-concurrent", type=int, default=2)
    parser.add_argument("--summarise", action="store_true", help="only re-summarise the JSON of an earlier run")
    args = parser.parse_args()
    if args.summarise:
        record = json.loads((RESULTS / "sensitivity_steps.json").read_text())
        record["agreement"] = agreement(record["policies"], record["deltas"])
        (RESULTS / "sensitivity_steps.json").write_text(json.dumps(record, indent=1) + "\n")
        write_markdown(record)
        return
    deltas = [float(d) for d in args.deltas.split(",")]
    study = parse_study({**STUDY, "train_steps": args.train_steps}, default_name="sensitivity-steps")
    sweep(study, args.out, RunOptions(max_concurrent=args.max_concurrent, progress="log"))
    rows = read_results(args.out)
    rows = rows[(rows["status"] == "ok") & rows["model_path"].notna()].sort_values("trial_id")
    policies = []
    for row in rows.to_dict("records"):
        source, _ = engines_of(row["direction"])
        model = load_model(
            ResultStore(args.out).model_location(row["model_path"]), row["algorithm"], study_dir=args.out
        )
        sweep_ = step_sweep(policy_returns(model, row["task"], source, args.episodes, seed=0), deltas)
        policies.append(
            {
                "trial_id": row["trial_id"],
                "algorithm": row["algorithm"],
                "task": row["task"],
                "engine": source,
                "j_source": row["j_source"],
                "by_delta": [
                    {
                        "delta": s.delta,
                        "S": s.norm,
                        "se": s.norm_stderr,
                        "debiased": s.debiased,
                        "j0": s.j0,
                        "curvature": s.curvature_norm,
                        "gradient": s.gradient,
                    }
                    for s in sweep_
                ],
            }
        )
        print(row["trial_id"], [round(s.norm, 2) for s in sweep_], flush=True)
    record = {
        "study": {**STUDY, "train_steps": args.train_steps},
        "episodes": args.episodes,
        "deltas": deltas,
        "policies": policies,
        "agreement": agreement(policies, deltas),
    }
    (RESULTS / "sensitivity_steps.json").write_text(json.dumps(record, indent=1) + "\n")
    write_markdown(record)


def agreement(policies: list[dict], deltas: list[float]) -> list[dict]:
    """Per task, S at each delta against S at the middle delta, over the policies whose S there is not 0."""
    mid = len(deltas) // 2
    out = []
    for task in sorted({p["task"] for p in policies}):
        group = [p for p in policies if p["task"] == task]
        s_at = np.array([[d["S"] for d in p["by_delta"]] for p in group])
        se_at = np.array([[d["se"] for d in p["by_delta"]] for p in group])
        flat = s_at[:, mid] == 0
        for i, delta in enumerate(deltas):
            if i == mid:
                continue
            ratio = s_at[~flat, i] / s_at[~flat, mid]
            within = np.abs(s_at[:, i] - s_at[:, mid]) <= 2 * np.sqrt(se_at[:, i] ** 2 + se_at[:, mid] ** 2)
            rho = stats.spearmanr(s_at[:, i], s_at[:, mid])[0] if len(group) > 2 else float("nan")
            out.append(
                {
                    "task": task,
                    "delta": delta,
                    "against": deltas[mid],
                    "policies": len(group),
                    "zero_at_middle": int(flat.sum()),
                    "median_ratio": float(np.median(ratio)) if len(ratio) else float("nan"),
                    "ratio_min": float(ratio.min()) if len(ratio) else float("nan"),
                    "ratio_max": float(ratio.max()) if len(ratio) else float("nan"),
                    "share_within_2se": float(np.mean(within)),
                    "spearman": float(rho),
                }
            )
    return out


def write_markdown(record: dict) -> None:
    deltas = record["deltas"]
    lines = [
        "# S(theta) across finite-difference step sizes",
        "",
        f"Generated by `python analysis/sensitivity_steps.py --deltas {','.join(f'{d:g}' for d in deltas)} "
        f"--train-steps {record['study']['train_steps']} --episodes {record['episodes']}`: "
        f"{len(record['policies'])} policies (PPO and A2C, InvertedPendulum and Hopper, both directions, "
        f"{record['study']['train_steps']} training steps), {record['episodes']} episodes per physics, the same "
        "episodes at every step size.",
        "",
        markdown_table(
            ["policy", "J_source", *(f"S at {d:g} (SE)" for d in deltas), f"curvature at {deltas[-1]:g}"],
            [
                [
                    p["trial_id"],
                    f"{p['j_source']:.1f}",
                    *(f"{d['S']:.1f} ({d['se']:.1f})" for d in p["by_delta"]),
                    f"{p['by_delta'][-1]['curvature']:.0f}",
                ]
                for p in record["policies"]
            ],
        ),
    ]
    lines += [
        "",
        "S at one delta against S at the middle one, per task: the ratio over the policies whose S at the middle "
        "delta is not 0; within 2 SE: the share of policies whose two S differ by at most twice the SE of the "
        "difference (the two share their episodes, so this SE is approximate).",
        "",
        "| task | delta | against | policies | S = 0 there | median S ratio | min - max | within 2 SE "
        "| Spearman across policies |",
        "|---|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for a in record["agreement"]:
        lines.append(
            f"| {a['task']} | {a['delta']:g} | {a['against']:g} | {a['policies']} | {a['zero_at_middle']} | "
            f"{a['median_ratio']:.2f} | {a['ratio_min']:.2f} - {a['ratio_max']:.2f} | {a['share_within_2se']:.0%} | "
            f"{a['spearman']:.2f} |"
        )
    (RESULTS / "sensitivity_steps.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
