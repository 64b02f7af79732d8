"""summary.json has one schema: readers validate it, and a summary of another version is refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import INVALID
from synthetic_results import write_synthetic

from shaprl_ray.analysis.options import fast
from shaprl_ray.analysis.pipeline import run_analysis
from shaprl_ray.analysis.summary import SCHEMA_VERSION, Summary, json_schema, read_summary
from shaprl_ray.cli import main
from shaprl_ray.errors import ShaprlError


@pytest.fixture(scope="module")
def analysed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("summary")
    data = write_synthetic(tmp / "data", algorithms=("PPO", "SAC"), configs=6)
    run_analysis(data, tmp / "a", fast())
    return tmp / "a"


def test_the_written_summary_reads_back_equal(analysed: Path) -> None:
    summary = read_summary(analysed)
    assert summary.schema_version == SCHEMA_VERSION
    assert Summary.model_validate_json((analysed / "summary.json").read_text()) == summary
    assert [s.scope for s in summary.surrogates] == ["pooled", "PPO", "SAC", "Hopper/mj2pb", "Hopper/pb2mj"]
    assert summary.surrogate("SAC") is not None and summary.surrogate("A2C") is None


def test_a_summary_of_another_version_or_shape_is_refused_in_one_line(analysed: Path, tmp_path: Path) -> None:
    data = json.loads((analysed / "summary.json").read_text())
    for name, broken, message in [
        ("old", {**data, "schema_version": 0}, "schema version 0"),
        ("renamed", {**data, "surrogates": [{**data["surrogates"][0], "kind": "pooled"}]}, "surrogates.0"),
        ("wrong-type", {**data, "study": {**data["study"], "n_rows": "many"}}, "study.n_rows"),
    ]:
        folder = tmp_path / INVALID / name
        folder.mkdir(parents=True)
        (folder / "summary.json").write_text(json.dumps(broken))
        with pytest.raises(ShaprlError, match=message) as info:
            read_summary(folder)
        assert "\n" not in str(info.value)
    assert main(["report", str(tmp_path / INVALID / "old")]) == 2


def test_a_summary_of_version_2_reads_without_its_figure_names(analysed: Path, tmp_path: Path) -> None:
    # Version 2 listed the report's figures; an analysis folder written then still renders.
    data = json.loads((analysed / "summary.json").read_text())
    (tmp_path / "summary.json").write_text(json.dumps({**data, "schema_version": 2, "figures": ["rankings"]}))
    assert read_summary(tmp_path) == read_summary(analysed)
    assert "figures" not in Summary.model_fields


def test_a_summary_of_version_3_reads_without_the_held_out_coverage(analysed: Path, tmp_path: Path) -> None:
    # Version 3 carried a coverage re-split from the calibration scores (it could not fail); its
    # analysis folders still render, with the coverage left to `shaprl validate`.
    data = json.loads((analysed / "summary.json").read_text())
    practice = data["practice"]
    assert practice["conformal"]
    held_out = {"coverage": 0.9, "coverage_by_cell": {"Hopper/mj2pb": 0.9}, "n": 6, "mean_half_width": 1.0}
    practice = {**practice, "conformal": [{**c, **held_out} for c in practice["conformal"]]}
    (tmp_path / "summary.json").write_text(json.dumps({**data, "schema_version": 3, "practice": practice}))
    assert read_summary(tmp_path) == read_summary(analysed)


def test_the_json_schema_names_every_part() -> None:
    schema = json_schema()
    assert {"surrogates", "rankings", "selections", "schema_version", "provenance"} <= set(schema["properties"])
    assert "SurrogateScore" in schema["$defs"]
