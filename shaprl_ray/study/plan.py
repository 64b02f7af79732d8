"""The plan: every trial a study will train, with its hyperparameters and seed, fixed in advance.

A plan row is a prefix of a dataset row (same column names, :data:`~shaprl_ray.store.schema.
PLAN_COLUMNS`): the trial's identity, its Table 1 hyperparameters (None where the algorithm has
none) and its budgets. Its ``source_env`` and ``target_env`` are the gymnasium ids of the study's
testbed (its declaration's sides, :class:`~shaprl_ray.vocab.Testbed`), which a trial makes and
records with the testbed's name as its ``testbed``. Configurations of one (algorithm, task,
direction) are drawn with an RNG seeded from the study's ``seed`` and that triple's name, so the
plan is reproducible and adding a task does not reshuffle the others. A declared testbed's
direction that trains where a built-in direction trains draws under that direction's name
(:func:`draw_direction`): studies of two testbeds with one seed then train the same policies, and
the analysis pairs their gaps. The plan is stored next to the results by
:class:`~shaprl_ray.store.results.ResultStore`.
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping
from typing import Any, TypedDict

from shaprl_ray.common import seeded_rng
from shaprl_ray.study import space
from shaprl_ray.study.study import Study
from shaprl_ray.vocab import DIRECTIONS, HYPERPARAMETERS, TABLE1, Range, Testbed, builtin_testbed, sides_of


class PlanRow(TypedDict):
    """One planned trial (the columns of :data:`~shaprl_ray.store.schema.PLAN_COLUMNS`)."""

    study: str
    trial_id: str
    config_id: str
    row_kind: str
    algorithm: str
    task: str
    direction: str
    source_env: str
    target_env: str
    seed: int
    learning_rate: float | None
    gamma: float | None
    clip_range: float | None
    n_steps: int | None
    gae_lambda: float | None
    vf_coef: float | None
    tau: float | None
    buffer_size: int | None
    ent_coef: float | None
    train_steps: int
    eval_episodes: int


def build_plan(study: Study, row_kind: str = "study") -> list[PlanRow]:
    """Every trial of ``study``: algorithms x tasks x directions x configs x seeds plan rows."""
    rows = []
    for algorithm in study.algorithms:
        ranges = study.search_space(algorithm)
        for task in study.tasks:
            for direction in study.directions:
                drawn_as = draw_direction(study.declared_testbed, task, direction)
                rng = seeded_rng(study.seed, f"{algorithm}/{task}/{drawn_as}")
                configs = space.sample(ranges, study.configs, rng)
                seeds = rng.integers(0, 2**31 - 1, size=(study.configs, study.seeds))
                for c, config in enumerate(configs):
                    for s in range(study.seeds):
                        rows.append(
                            plan_row(
                                study.name,
                                algorithm,
                                task,
                                direction,
                                config,
                                int(seeds[c, s]),
                                study.train_steps,
                                study.eval_episodes,
                                row_kind,
                                testbed=study.declared_testbed,
                                config_id=f"{algorithm}-{task}-{direction}-c{c:03d}",
                                trial_suffix=f"s{s}",
                                ranges=None if algorithm in TABLE1 else ranges,
                            )
                        )
    return rows


def draw_direction(testbed: Testbed, task: str, direction: str) -> str:
    """The direction whose name seeds the draws of ``direction``'s configurations and seeds.

    A built-in testbed's own (twin and pybullet-gym draw alike, so their studies pair). In a
    declared testbed: the built-in direction that trains in the same environment, where one does
    (MuJoCo's own ``<Task>-v5`` or the task's PyBullet twin, with no kwargs or scales), so a study
    of Hopper against perturbed Hopper trains the policies a twin study of Hopper trains and only
    the targets differ; otherwise its own name.
    """
    if testbed.builtin:
        return direction
    trains_in = testbed.side(task, sides_of(direction)[0])
    twin = builtin_testbed("twin").tasks.get(task, {})
    for name, (source, _) in DIRECTIONS.items():
        if twin.get(source) == trains_in:
            return name
    return direction


def plan_row(
    study: str,
    algorithm: str,
    task: str,
    direction: str,
    config: Mapping[str, Any],
    seed: int,
    train_steps: int,
    eval_episodes: int,
    row_kind: str = "study",
    testbed: str | Testbed = "twin",
    config_id: str | None = None,
    trial_suffix: str | None = None,
    ranges: Mapping[str, Range] | None = None,
) -> PlanRow:
    """One plan row; checks ``config`` against Table 1 (``shaprl validate`` builds its rows here too).

    :param testbed: whose environments the ids name: a built-in testbed's name
        (:data:`~shaprl_ray.vocab.TESTBEDS`) or a declaration
    :param ranges: the space a study declared for an algorithm beyond Table 1 (None: Table 1's)
    """
    space.validate_config(algorithm, config, ranges)
    declared = testbed if isinstance(testbed, Testbed) else builtin_testbed(testbed)
    source, target = sides_of(direction)
    config_id = config_id or f"{algorithm}-{task}-{direction}-{uuid.uuid4().hex[:8]}"
    hyperparameters = {name: config.get(name) for name in HYPERPARAMETERS}
    return PlanRow(
        study=study,
        trial_id=f"{config_id}-{trial_suffix or f's{seed}'}",
        config_id=config_id,
        row_kind=row_kind,
        algorithm=algorithm,
        task=task,
        direction=direction,
        source_env=declared.side(task, source).id,
        target_env=declared.side(task, target).id,
        seed=int(seed),
        train_steps=int(train_steps),
        eval_episodes=int(eval_episodes),
        **hyperparameters,  # type: ignore[typeddict-item]
    )
