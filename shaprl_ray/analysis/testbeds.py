"""Testbeds side by side: a change of engine against a change of parameters, on the same policies.

A study of the ``twin`` testbed (MuJoCo against its PyBullet twin: a change of engine) and a study
of a declared testbed whose side ``b`` is MuJoCo with perturbed physics (a change of parameters)
train the same policies where they train in the same environment with the same study seed: the
plan draws their configurations and seeds alike (:func:`shaprl_ray.study.plan.draw_direction`).
Pooled (``--pool testbed``), their rows form **arms**: the rows of one task, testbed and direction,
policies trained in one environment and evaluated in another. Two arms of different testbeds
that hold rows of the same algorithm, configuration (its hyperparameter values) and seed are
**paired** row by row, and their difference is what the second target changes over the first.

Per arm: the mean target over its configurations (each configuration's seed mean weighing the
same) with a percentile bootstrap interval over configurations. Per pair of arms (all algorithms
together, and each algorithm where there are several): the mean paired difference ``A - B`` over
configurations, its cluster bootstrap interval (configurations resampled, their seeds together),
a sign-flip permutation p (under no difference each configuration's mean difference is as likely
negative as positive, :func:`~shaprl_ray.analysis.sign_flip.sign_flip_test`: exact over all
``2^n`` flips up to 16 configurations, ``permutations`` random flips beyond), Holm across the pairs,
and the mean paired difference of ``j_source``: near 0 where the pairs trained the same policy,
so that the difference is the targets' alone.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pandas as pd

from shaprl_ray.analysis.multiple_testing import holm_adjusted
from shaprl_ray.analysis.sign_flip import sign_flip_test
from shaprl_ray.analysis.summary import TESTBEDS_FILE, ArmPair, ArmRecord, SideBySideSection
from shaprl_ray.common import seeded_rng
from shaprl_ray.vocab import HYPERPARAMETERS, Side

ALL = "all"
ARM = ("task", "testbed", "direction")


def _configuration(rows: pd.DataFrame) -> pd.Series:
    """Each row's configuration as one key: its hyperparameter values (rounded, so a value that
    went through two files is one value)."""
    values = rows[[h for h in HYPERPARAMETERS if h in rows]].apply(pd.to_numeric, errors="coerce").round(12)
    return pd.Series([str(tuple(row)) for row in values.to_numpy(dtype=float)], index=rows.index, dtype=object)


def _digest(rows: pd.DataFrame, side: str) -> pd.Series:
    """Each row's digest of its ``side`` (``source`` or ``target``) environment."""
    ids = rows[f"{side}_env"]
    digests = rows[f"{side}_env_digest"] if f"{side}_env_digest" in rows else pd.Series(None, index=rows.index)
    # A row written before the digests made its side from the id alone (no kwargs, no scales).
    return digests.where(digests.notna(), ids.map(lambda i: Side(str(i)).digest()))


def change_of(source: str, source_digest: str, target: str, target_digest: str) -> str:
    """What an arm's target changes over its source: ``environment`` (another id: another engine or
    port), ``parameters`` (the same id with other kwargs or physics scales) or ``none``."""
    if source != target:
        return "environment"
    return "parameters" if source_digest != target_digest else "none"


def _bootstrap(means: np.ndarray, n_boot: int, rng: np.random.Generator) -> tuple[float | None, float | None]:
    """95% percentile interval of the mean of ``means`` over configurations resampled with replacement."""
    if len(means) < 2:
        return None, None
    draws = means[rng.integers(0, len(means), size=(n_boot, len(means)))].mean(axis=1)
    low, high = np.percentile(draws, [2.5, 97.5])
    return float(low), float(high)


def compare_testbeds(
    frame: pd.DataFrame,
    y: pd.Series,
    target: str,
    out: Path,
    n_boot: int = 2000,
    permutations: int = 999,
    seed: int = 0,
) -> SideBySideSection | None:
    """The arms and paired comparisons of ``frame``'s testbeds (see the module docstring), with the
    paired rows written to ``out/testbeds.parquet``; None where the rows come from one testbed.

    :param y: the analysed target per row of ``frame``
    :param n_boot: bootstrap draws per interval
    :param permutations: random sign flips where there are too many configurations to enumerate them
    """
    if frame["testbed"].nunique() < 2:
        return None
    rng = seeded_rng(seed, "testbeds")
    rows = frame.assign(
        _y=y.to_numpy(dtype=float),
        _config=_configuration(frame),
        _source_digest=_digest(frame, "source"),
        _target_digest=_digest(frame, "target"),
    )
    arms: list[ArmRecord] = []
    for (task, testbed, direction), g in rows.groupby(list(ARM), sort=True):
        first = g.iloc[0]
        means = g.groupby("config_id")["_y"].mean().to_numpy(dtype=float)
        low, high = _bootstrap(means, n_boot, rng)
        arms.append(
            ArmRecord(
                task=task,
                testbed=testbed,
                direction=direction,
                source_env=first["source_env"],
                source_env_digest=first["_source_digest"],
                target_env=first["target_env"],
                target_env_digest=first["_target_digest"],
                change=change_of(
                    first["source_env"], first["_source_digest"], first["target_env"], first["_target_digest"]
                ),
                n_rows=len(g),
                n_configs=len(means),
                mean=float(means.mean()),
                ci_low=low,
                ci_high=high,
            )
        )
    pairs: list[ArmPair] = []
    paired_rows: list[pd.DataFrame] = []
    key = ["algorithm", "_config", "seed"]
    for a, b in itertools.combinations(arms, 2):
        if a.task != b.task or a.testbed == b.testbed:
            continue
        A = rows[(rows["task"] == a.task) & (rows["testbed"] == a.testbed) & (rows["direction"] == a.direction)]
        B = rows[(rows["task"] == b.task) & (rows["testbed"] == b.testbed) & (rows["direction"] == b.direction)]
        columns = [*key, "config_id", "_y", "j_source", "_source_digest", "source_env"]
        both = A[columns].merge(B[columns], on=key, suffixes=("_a", "_b"))
        if both.empty:
            continue
        both = both.assign(
            task=a.task,
            arm_a=f"{a.testbed} {a.direction}",
            arm_b=f"{b.testbed} {b.direction}",
            difference=both["_y_a"] - both["_y_b"],
            j_source_difference=both["j_source_a"] - both["j_source_b"],
        )
        same = bool(
            (
                (both["source_env_a"] == both["source_env_b"]) & (both["_source_digest_a"] == both["_source_digest_b"])
            ).all()
        )
        paired_rows.append(both)
        algorithms = sorted(set(both["algorithm"]))
        for algorithm in [ALL, *algorithms] if len(algorithms) > 1 else [ALL]:
            part = both if algorithm == ALL else both[both["algorithm"] == algorithm]
            per_config = part.groupby("config_id_a")[["difference", "j_source_difference"]].mean()
            d = per_config["difference"].to_numpy(dtype=float)
            low, high = _bootstrap(d, n_boot, rng)
            _, p, _, flips = sign_flip_test(d, seed=seed, permutations=permutations, two_sided=True)
            pairs.append(
                ArmPair(
                    task=a.task,
                    algorithm=algorithm,
                    arm_a=f"{a.testbed} {a.direction}",
                    arm_b=f"{b.testbed} {b.direction}",
                    change_a=a.change,
                    change_b=b.change,
                    same_training=same,
                    n_pairs=len(part),
                    n_configs=len(d),
                    mean_a=float(part.groupby("config_id_a")["_y_a"].mean().mean()),
                    mean_b=float(part.groupby("config_id_a")["_y_b"].mean().mean()),
                    difference=float(d.mean()),
                    ci_low=low,
                    ci_high=high,
                    p_sign_flip=p,
                    flips=flips,
                    j_source_difference=float(per_config["j_source_difference"].mean()),
                )
            )
    adjusted = holm_adjusted([p.p_sign_flip for p in pairs])
    pairs = [p.model_copy(update={"p_holm": q}) for p, q in zip(pairs, adjusted, strict=True)]
    if paired_rows:
        table = pd.concat(paired_rows, ignore_index=True)
        table = table.rename(columns={"_y_a": "value_a", "_y_b": "value_b"})
        keep = ["task", "algorithm", "arm_a", "arm_b", "config_id_a", "config_id_b", "seed", "value_a", "value_b"]
        table[[*keep, "difference", "j_source_a", "j_source_b"]].to_parquet(out / TESTBEDS_FILE, index=False)
    return SideBySideSection(target=target, arms=arms, pairs=pairs, n_boot=n_boot)
