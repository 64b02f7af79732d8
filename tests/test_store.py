"""The results store: atomic writes, corrupt files moved aside, old folders read and resumed, URIs."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from synthetic_results import synthetic_rows

from shaprl_ray.envs.twin import TWIN_VERSION
from shaprl_ray.errors import DatasetError, StudyError
from shaprl_ray.store import results
from shaprl_ray.store.results import CORRUPT_DIR, RESULTS_DIR, ResultStore, read_results
from shaprl_ray.study.plan import build_plan
from shaprl_ray.study.study import parse_study

LEGACY = Path(__file__).parent / "data" / "legacy-sweep-0.1.0"
# The study that wrote LEGACY with shaprl-ray 0.1.0 (commit 5c788a5): its rows say `kind`, not `row_kind`.
LEGACY_STUDY = {
    "preset": "smoke",
    "name": "legacy",
    "algorithms": ["PPO", "A2C"],
    "tasks": ["InvertedPendulum"],
    "directions": ["mj2pb"],
    "configs": 2,
    "train_steps": 128,
    "eval_episodes": 1,
}


def _rows(n: int = 3) -> list[dict]:
    return synthetic_rows(configs=n, seeds=1, algorithms=("PPO",), contexts=(("Hopper", "mj2pb"),))


def test_a_row_appears_whole_or_not_at_all(tmp_path: Path, monkeypatch) -> None:
    store = ResultStore(tmp_path)
    row = _rows(1)[0]
    store.write_row(row)
    assert store.statuses() == {row["trial_id"]: "ok"}

    # A crash between writing the bytes and renaming them into place leaves the folder as it was:
    # no partial file under the final name, no temporary left behind.
    def crash(path: str) -> None:
        raise OSError("disk gone")

    monkeypatch.setattr(results, "_fsync", crash)
    second = {**row, "trial_id": "second"}
    with pytest.raises(OSError, match="disk gone"):
        store.write_row(second)
    monkeypatch.undo()
    assert sorted(p.name for p in (tmp_path / RESULTS_DIR).iterdir()) == [f"{row['trial_id']}.parquet"]
    assert store.statuses() == {row["trial_id"]: "ok"}


def test_an_unusable_row_file_is_moved_aside_and_its_trial_counts_as_missing(tmp_path: Path) -> None:
    store = ResultStore(tmp_path)
    good, *_ = rows = _rows(2)
    store.write_row(good)
    (tmp_path / RESULTS_DIR / "garbage.parquet").write_bytes(b"not parquet at all")
    store.write_rows([{**rows[1], "trial_id": "bad-vocab"}], name="bad-vocab")
    # a row file whose content breaks the schema's vocabulary, written around the store
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / RESULTS_DIR / "bad-vocab.parquet")
    pq.write_table(
        table.set_column(table.schema.get_field_index("algorithm"), "algorithm", [["TD3"]]),
        tmp_path / RESULTS_DIR / "bad-vocab.parquet",
    )
    with pytest.raises(DatasetError, match=r"unreadable|unknown value"):
        read_results(tmp_path)
    assert store.statuses() == {good["trial_id"]: "ok"}
    moved = sorted(p.name for p in (tmp_path / RESULTS_DIR / CORRUPT_DIR).iterdir())
    assert moved == ["bad-vocab.parquet", "garbage.parquet"]
    assert list(read_results(tmp_path)["trial_id"]) == [good["trial_id"]]


def test_a_different_plan_in_the_same_folder_is_refused_and_nothing_is_written(tmp_path: Path) -> None:
    study = parse_study(LEGACY_STUDY)
    store = ResultStore(tmp_path)
    store.write_plan(study.to_toml(), build_plan(study))
    store.write_plan(study.to_toml(), build_plan(study))  # the same plan again: a resume
    other = parse_study({**LEGACY_STUDY, "seed": 1})
    before = (tmp_path / "plan.parquet").read_bytes()
    with pytest.raises(StudyError, match="different study or seed"):
        store.write_plan(other.to_toml(), build_plan(other))
    assert (tmp_path / "plan.parquet").read_bytes() == before


def test_the_folder_of_an_earlier_version_reads_in_todays_schema(tmp_path: Path) -> None:
    shutil.copytree(LEGACY, tmp_path / "legacy")
    frame = read_results(tmp_path / "legacy")
    assert len(frame) == 4 and set(frame["row_kind"]) == {"study"} and "kind" not in frame
    assert frame["shaprl_version"].isna().all()  # that version did not record itself
    assert set(frame["twin_version"]) == {"1"}  # it trained in the first twin
    store = ResultStore(tmp_path / "legacy")
    study = parse_study(LEGACY_STUDY)
    store.write_plan(study.to_toml(), build_plan(study))  # its plan is this study's plan
    assert list(store.read_plan()["row_kind"]) == ["study"] * 4


@pytest.mark.slow
def test_a_sweep_folder_of_an_earlier_version_resumes(ray_local, tmp_path: Path) -> None:
    from shaprl_ray.training.sweep import RunOptions, sweep

    folder = tmp_path / "legacy"
    shutil.copytree(LEGACY, folder)
    missing = sorted((folder / RESULTS_DIR).glob("*.parquet"))[0]
    missing.unlink()
    summary = sweep(parse_study(LEGACY_STUDY), folder, RunOptions(progress="off"))
    assert (summary.ran, summary.ok, summary.missing) == (1, 4, 0)
    frame = read_results(folder).set_index("trial_id")
    assert frame.loc[missing.stem, "shaprl_version"] is not None
    assert frame.drop(index=missing.stem)["shaprl_version"].isna().all()  # the old rows were not retrained
    assert frame.loc[missing.stem, "twin_version"] == TWIN_VERSION != "1"  # the analysis must not pool them
    assert (folder / "command.txt").read_text().count("\n") == 1


def test_a_uri_store_goes_through_the_same_code(tmp_path: Path) -> None:
    store = ResultStore(f"file://{tmp_path}")
    assert store.location == f"file://{tmp_path}" and store.local  # file:// is a local disk: fsync applies
    rows = _rows(2)
    for row in rows:
        store.write_row(row)
    assert set(store.statuses()) == {r["trial_id"] for r in rows}
    assert sorted(read_results(store.location)["trial_id"]) == sorted(read_results(tmp_path)["trial_id"])
    store.remove_rows([rows[0]["trial_id"]])
    assert set(store.statuses()) == {rows[1]["trial_id"]}
    assert ResultStore(tmp_path).fingerprint() == store.fingerprint()


def test_each_command_that_ran_on_a_folder_is_recorded(tmp_path: Path) -> None:
    store = ResultStore(tmp_path)
    store.record_command(["shaprl", "sweep", "--study", "my study.toml"])
    store.record_command(["shaprl", "sweep", "--retry-failed"])
    lines = (tmp_path / "command.txt").read_text().splitlines()
    assert len(lines) == 2 and lines[0].endswith("shaprl sweep --study 'my study.toml'")
