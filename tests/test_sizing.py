"""Sizing a study from data (``shaprl size``): on synthetic datasets whose answer is known, and the
importance model on draws from itself."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from synthetic_results import synthetic_rows

from shaprl_ray.analysis import sizing_model
from shaprl_ray.analysis.options import fast
from shaprl_ray.analysis.pipeline import load, run_analysis
from shaprl_ray.analysis.sizing import layout, size_dataset
from shaprl_ray.analysis.sizing_answer import describe, write_record
from shaprl_ray.analysis.sizing_options import SizingOptions, Targets
from shaprl_ray.cli import main
from shaprl_ray.errors import DatasetError, ShaprlError
from shaprl_ray.store.results import ResultStore
from shaprl_ray.vocab import TABLE1

ALGORITHMS = ("PPO", "SAC")
CONTEXTS = (("Hopper", "mj2pb"), ("Hopper", "pb2mj"), ("Walker2d", "mj2pb"), ("Walker2d", "pb2mj"))
#: Every hyperparameter matters, each twice as much as the next: the true ranking is strong.
WEIGHTS = (1000.0, 500.0, 250.0, 125.0)


def _position(algorithm: str, name: str, value: float) -> float:
    """Where ``value`` lies in Table 1's range of ``name``, 0 to 1 (in logs where it samples so)."""
    r = TABLE1[algorithm][name]
    if r.log:
        return float(np.log(value / r.low) / np.log(r.high / r.low))
    return float((value - r.low) / (r.high - r.low))


def _write(path: Path, *, ranked: bool, configs: int = 12, seeds: int = 2, noise: float = 10.0) -> Path:
    """A dataset of PPO and SAC in four contexts whose gap is, per algorithm, WEIGHTS times its four
    hyperparameters' positions (``ranked``), or seed noise alone."""
    rows = synthetic_rows(configs, seeds, ALGORITHMS, CONTEXTS, noise=noise, pure_noise=True)
    for row in rows:
        if ranked:
            names = list(TABLE1[row["algorithm"]])
            row["gap"] += sum(w * _position(row["algorithm"], h, row[h]) for w, h in zip(WEIGHTS, names, strict=True))
        row["j_source"] = row["j_target"] + row["gap"]
    ResultStore(path).write_rows(rows, name="all")
    return path


def _options(**overrides) -> SizingOptions:
    analysis = fast(scopes=("algorithm",))
    quick = {
        "analysis": replace(analysis, surrogate=replace(analysis.surrogate, threads=1)),
        "replicates": 8,
        "informative_replicates": 1,
        "draws": 40,
        "studies": 100,
    }
    return SizingOptions(**{**quick, **overrides})


@pytest.fixture(scope="module")
def ranked(tmp_path_factory) -> Path:
    return _write(tmp_path_factory.mktemp("ranked") / "data", ranked=True)


@pytest.fixture(scope="module")
def ranked_record(ranked):
    return size_dataset(ranked, _options())


def test_a_strong_ranking_is_recovered_at_small_sizes(ranked_record) -> None:
    N = ranked_record.data["configs"]
    for scope in ranked_record.scopes:
        tau = {(p.configs, p.seeds): p for p in scope.curves["tau"]}
        top = {(p.configs, p.seeds): p for p in scope.curves["top1"]}
        assert tau[(N // 2, 1)].estimate >= 0.8 and tau[(N, 1)].estimate >= 0.95, scope.scope
        assert top[(N // 2, 1)].estimate >= 0.95
        assert tau[(N // 2, 1)].measured >= 0.8  # the subsamples agree with the full dataset too
        assert np.argmax(scope.truth) == 0  # learning_rate, the largest weight
    r = ranked_record.recommendation
    assert r.reached and not r.extrapolated and r.configs <= N and r.seeds == 1
    assert r.trials == r.configs * 1 * 8  # 2 algorithms x 4 contexts
    assert set(r.decided_by) <= set(ALGORITHMS)


def test_the_extrapolated_part_of_each_curve_is_marked(ranked_record) -> None:
    N, S = ranked_record.data["configs"], ranked_record.data["seeds"]
    for scope in ranked_record.scopes:
        for metric, points in scope.curves.items():
            assert points, metric
            for p in points:
                assert p.extrapolated == (p.configs > N or p.seeds > S)
                assert p.low <= p.estimate + 1e-9 or metric == "informative"
            assert max(p.configs for p in points) == 4 * N  # extrapolate: 4 times the dataset's
            assert any(p.extrapolated for p in points) and any(not p.extrapolated for p in points)
            assert all(p.measured is None for p in points if p.extrapolated)


def test_informative_is_the_analysis_verdict(ranked, ranked_record) -> None:
    options = _options()
    summary = run_analysis(
        ranked, ranked / "analysis", replace(options.analysis, practice=replace(fast().practice, enabled=False))
    )
    verdicts = {s.scope: s.informative for s in summary.surrogates}
    assert {s.scope: s.informative for s in ranked_record.scopes} == verdicts
    assert all(verdicts.values())


def test_a_pure_noise_dataset_never_reaches_the_target_and_says_so(tmp_path) -> None:
    record = size_dataset(_write(tmp_path / "noise", ranked=False), _options(informative_replicates=0))
    r = record.recommendation
    assert not r.reached and r.configs is None
    assert set(r.decided_by) == set(ALGORITHMS)
    assert "no size up to 48 configurations" in r.why
    assert "not reached" in describe(record)
    for scope in record.scopes:
        assert scope.cheapest is None
        # the subsamples agree with the dataset's own ranking near its full size, as they share it:
        # that is why the estimate is the model's, against the truth
        measured = [(p.measured, p.estimate) for p in scope.curves["tau"] if p.measured is not None]
        assert max(m for m, _ in measured) > max(e or 0.0 for _, e in measured)


def test_the_record_is_plain_json_with_the_answer(ranked_record, tmp_path) -> None:
    path = write_record(ranked_record, tmp_path)
    data = json.loads(path.read_text())
    assert data["recommendation"]["configs"] == ranked_record.recommendation.configs
    assert {s["scope"] for s in data["scopes"]} == set(ALGORITHMS)
    assert "extrapolated" in data["model"]
    # what a cost model needs to price the answer
    assert data["data"]["contexts"] == sorted(f"{t}/{d}" for t, d in CONTEXTS)
    assert data["data"]["algorithms"] == sorted(ALGORITHMS) and data["data"]["train_steps"] == [1000]
    r = data["recommendation"]
    assert r["trials"] == r["configs"] * r["seeds"] * data["data"]["cells"]


def test_bad_input_is_one_line(tmp_path, capsys) -> None:
    one_seed = _write(tmp_path / "one-seed", ranked=True, seeds=1)
    few = _write(tmp_path / "few", ranked=True, configs=9)
    with pytest.raises(DatasetError, match="at least 2 seeds"):
        layout(load(one_seed, "gap")[0])
    with pytest.raises(DatasetError, match="at least 10 configurations per context"):
        layout(load(few, "gap")[0])
    for dataset, needs in ((one_seed, "2 seeds"), (few, "10 configurations")):
        assert main(["size", str(dataset), "--out", str(tmp_path / "size.json")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needs in err, err
    assert main(["size", str(few), "--budget", "7", "--out", str(tmp_path / "size.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "budgets (steps): 1000" in err, err  # names the budget the rows have
    assert not (tmp_path / "size.json").exists()


def test_an_unknown_target_scope_is_named(ranked) -> None:
    with pytest.raises(ShaprlError, match="target scope 'TD3' is neither a scope type"):
        size_dataset(ranked, _options(targets=Targets(scopes=("TD3",))))


def test_the_command_writes_the_record(ranked, tmp_path, capsys) -> None:
    out = tmp_path / "size.json"
    argv = ["size", str(ranked), "--scopes", "algorithm", "--replicates", "2", "--informative-replicates", "0"]
    assert (
        main(
            [
                *argv,
                "--threads",
                "1",
                "--configs",
                "6,12",
                "--draws",
                "20",
                "--null-permutations",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "cheapest:" in printed and str(out) in printed
    assert json.loads(out.read_text())["options"]["configs"] == [6, 12]


# --- the importance model on draws from itself ---------------------------------------------------


def _population(rng: np.random.Generator, N: int, S: int, C: np.ndarray, E: np.ndarray):
    """Each configuration's contribution and each seed's, as the model's linear picture has them."""
    k = len(C)
    return rng.multivariate_normal(np.zeros(k), C, size=N), rng.multivariate_normal(np.zeros(k), E, size=(N, S))


def test_the_importance_model_recovers_its_components_from_subsamples() -> None:
    rng = np.random.default_rng(0)
    N, S = 60, 3
    C, E = np.diag([400.0, 100.0, 25.0]), np.diag([900.0, 100.0, 100.0])
    mu, floor = np.array([100.0, 40.0, 0.0]), np.array([10.0, 10.0, 10.0])
    truth = sizing_model.ImportanceModel(mu, floor, 1.0, C, E, mu, N, S)
    configs, seeds = _population(rng, N, S, C, E)

    def importance(chosen: np.ndarray, s: int) -> np.ndarray:
        kept = np.argsort(rng.random((len(chosen), S)), axis=1)[:, :s]  # s seeds of each, at random
        per_config = configs[chosen] + np.take_along_axis(seeds[chosen], kept[..., None], axis=1).mean(axis=1)
        return truth.mean(len(chosen), s) + per_config.mean(axis=0)

    reference = importance(np.arange(N), S)
    samples = {
        (n, s): np.array([importance(rng.choice(N, n, replace=False), s) for _ in range(200)])
        for n in (8, 15, 30, 60)
        for s in (1, 2, 3)
        if (n, s) != (N, S)
    }
    model = sizing_model.fit(reference, floor, samples, N, S)
    # the components of this finite population (what subsampling it can see)
    seed_part = np.mean([np.cov(seeds[c], rowvar=False) for c in range(N)], axis=0)
    config_part = np.cov(configs + seeds.mean(axis=1), rowvar=False) - seed_part / S
    scale = np.diag(config_part) + np.diag(seed_part)
    assert np.all(np.abs(np.diag(model.C) - np.diag(config_part)) < 0.15 * scale)
    assert np.all(np.abs(np.diag(model.E) - np.diag(seed_part)) < 0.15 * scale)
    assert abs(model.power - 1.0) <= 0.25
    # the truth: the dataset's importances beyond the floor, within the dataset's own noise of mu
    assert np.all(np.abs(model.mu - mu)[:2] < 3 * truth.sd(N, S)[:2] + 2.0)
    assert model.mu[2] < 0.25 * model.mu[1]  # at the floor: near none (the noise, in quadrature)


def test_agreement_with_the_truth_grows_with_size_and_is_nil_without_a_ranking() -> None:
    normals = sizing_model.normals(np.random.default_rng(1), 2000, 3)
    eye = np.eye(3)
    model = sizing_model.ImportanceModel(
        np.array([30.0, 20.0, 10.0]), np.zeros(3), 1.0, 400 * eye, 400 * eye, np.zeros(3), 20, 2
    )
    tau, top = sizing_model.study_agreement(model, [(5, 1), (50, 1), (500, 1), (50, 5)], normals)
    assert tau[0] < tau[1] < tau[2] and top[0] < top[1] < top[2]
    assert tau[2] > 0.95 and top[2] > 0.95
    assert tau[1] < tau[3] < tau[2]  # seeds help, configurations more
    flat = replace(model, mu=np.full(3, 20.0))
    tau, top = sizing_model.study_agreement(flat, [(5, 1), (500, 1)], normals)
    assert np.all(tau == 0) and np.allclose(top, 1 / 3, atol=0.05)


def test_the_probit_stays_finite_where_every_verdict_agrees() -> None:
    sizes = [(n, s) for n in (5, 10, 20) for s in (1, 2) for _ in range(3)]
    yes = sizing_model.fit_probit(sizes, [True] * len(sizes)).predict([(5, 1), (20, 2), (80, 2)])
    assert np.all(np.isfinite(yes)) and np.all(yes[:, 0] > 0.9)
    assert np.all(yes[:, 1] <= yes[:, 0]) and np.all(yes[:, 0] <= yes[:, 2])
    assert yes[2, 2] - yes[2, 1] >= yes[1, 2] - yes[1, 1]  # wider where it extrapolates
    grows = sizing_model.fit_probit(sizes, [n >= 10 for n, _ in sizes]).predict([(5, 1), (40, 1)])
    assert grows[0, 0] < 0.3 < 0.9 < grows[1, 0]
