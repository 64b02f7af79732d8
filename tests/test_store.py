"""The results store: atomic writes, corrupt files moved aside, old folders read and resumed, URIs."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pandas as pd
import pytest
from synthetic_results import synthetic_rows

from shaprl_ray.envs.twin import TWIN_VERSION
from shaprl_ray.errors import DatasetError, StudyError
from shaprl_ray.store import lease as folder_lease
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
        table.set_column(table.schema.get_field_index("direction"), "direction", [["mj2mj"]]),
        tmp_path / RESULTS_DIR / "bad-vocab.parquet",
    )
    with pytest.raises(DatasetError, match=r"unreadable|unknown value"):
        read_results(tmp_path)
    assert store.statuses() == {good["trial_id"]: "ok"}
    moved = sorted(p.name.split(".", 1)[0] for p in (tmp_path / RESULTS_DIR / CORRUPT_DIR).iterdir())
    assert moved == ["bad-vocab", "garbage"]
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
    assert (frame["budget"] == frame["train_steps"]).all()  # written before checkpoints: its final budget
    assert len(read_results(tmp_path / "legacy", budget=int(frame["train_steps"].iloc[0]))) == 4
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
    # The folder predates checkpoints: its resumed trial records the final budget only, as the others did.
    assert len(read_results(folder, budget="all")) == 4 and (frame["budget"] == frame["train_steps"]).all()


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


def test_a_lost_row_never_replaces_a_finished_one(tmp_path: Path) -> None:
    store = ResultStore(tmp_path)
    ok, failed, other = (dict(r) for r in _rows(3))
    store.write_row(ok)
    store.write_row({**failed, "status": "failed", "error": "ValueError: x", "error_kind": "trial", "gap": None})
    for row in (ok, failed):
        assert not store.write_lost_row(row, "its node died", "node_died")
    assert store.statuses() == {ok["trial_id"]: "ok", failed["trial_id"]: "failed"}
    # a trial with no row, or only a lost one, gets the newest loss
    assert store.write_lost_row({**other, "attempts": 1}, "its worker died", "worker_died")
    assert store.write_lost_row({**other, "attempts": 2}, "its node died", "node_died")
    frame = read_results(tmp_path).set_index("trial_id")
    assert frame.loc[other["trial_id"], ["status", "error_kind", "attempts"]].tolist() == ["lost", "node_died", 2]
    assert pd.isna(frame.loc[other["trial_id"], "gap"])  # no measurement survives into a lost row
    assert pd.isna(frame.loc[ok["trial_id"], "error_kind"])
    with pytest.raises(ValueError, match="infrastructure"):
        store.write_lost_row(other, "x", "trial")  # a trial's own failure is never "lost"


def test_create_only_writes_keep_what_is_there(tmp_path: Path) -> None:
    store = ResultStore(tmp_path)
    path = store.path("x.bin")
    assert store.put(path, b"first", create_only=True)
    assert not store.put(path, b"second", create_only=True)
    assert (tmp_path / "x.bin").read_bytes() == b"first"
    assert [p.name for p in tmp_path.iterdir()] == ["x.bin"]  # no temporary left behind


def test_attempts_are_counted_over_runs_and_cleared_on_request(tmp_path: Path) -> None:
    store = ResultStore(tmp_path)
    assert store.attempts("a") == 0 and store.attempt_counts() == {}
    assert [store.begin_attempt("a", {"node_id": "n1"}) for _ in range(3)] == [1, 2, 3]
    assert store.begin_attempt("b", {}) == 1
    assert ResultStore(tmp_path).attempt_counts() == {"a": 3, "b": 1}  # a later run sees them
    store.clear_attempts(["a", "never-started"])
    assert store.attempt_counts() == {"b": 1}


def test_one_lease_per_folder(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(folder_lease, "LOCK_SETTLE_S", 0.05)
    store = ResultStore(tmp_path)
    first = store.acquire_lock({"host": "h1", "pid": 11})
    # its flock is held: refused at once, whatever the caller believes
    with pytest.raises(StudyError, match=r"another driver is running this folder \(host h1, pid 11; its lease"):
        store.acquire_lock({"host": "h2", "pid": 22}, alive=lambda lease: False)
    first.renew()
    assert first.alive_file is not None
    first.alive_file.close()  # what its process's death does: the kernel drops the flock
    second = store.acquire_lock({"host": "h2", "pid": 22})  # free, on this kernel: taken over at once
    with pytest.raises(StudyError, match="taken over by another"):
        first.renew()
    first.release()  # not its lease any more: leaves the new holder's alone
    assert (store.read_lock() or {})["pid"] == 22
    second.release()
    assert store.read_lock() is None

    # Where the folder has no flock (an object store, a mount without locks), renewals decide.
    monkeypatch.setattr(folder_lease, "hold_alive_file", lambda folder: None)
    first = store.acquire_lock({"host": "h1", "pid": 11})
    # a live (or unknowable) holder keeps the folder until its lease expires
    with pytest.raises(StudyError, match=r"another driver is running this folder \(host h1, pid 11; its lease"):
        store.acquire_lock({"host": "h2", "pid": 22})
    with pytest.raises(StudyError, match="another driver"):
        store.acquire_lock({"host": "h2", "pid": 22}, alive=lambda lease: True)
    # a holder seen dead (its cluster's actor gone) is taken over at once
    second = store.acquire_lock({"host": "h2", "pid": 22}, alive=lambda lease: lease["pid"] != 11)
    with pytest.raises(StudyError, match="taken over by another"):
        first.renew()
    second.release()
    # an expired lease is free for anyone
    store.acquire_lock({"host": "h3", "pid": 33}, ttl_s=0.0)
    assert store.acquire_lock({"host": "h4", "pid": 44}).lease["host"] == "h4"
    # a lease that missed its renewals (its holder elsewhere, silent) is waited out, then taken over
    ResultStore(tmp_path / "b").acquire_lock({"host": "h5"}, ttl_s=1.0)
    time.sleep(0.5)  # half its life gone: a renewal (every quarter) is overdue
    start = time.monotonic()
    assert ResultStore(tmp_path / "b").acquire_lock({"host": "h6"}).lease["host"] == "h6"
    assert 0.3 < time.monotonic() - start < 2.0


def test_a_storage_marker_is_seen_where_the_folder_is(tmp_path: Path) -> None:
    store = ResultStore(tmp_path / "shared")
    name = store.write_marker()
    assert name.startswith(".storage-") and store.sees_marker(name)
    elsewhere = ResultStore(tmp_path / "a-disk-of-its-own")  # what a node with its own disk sees
    assert not elsewhere.sees_marker(name) and not (tmp_path / "a-disk-of-its-own").exists()
    store.remove_marker(name)
    assert not store.sees_marker(name)


def test_rows_of_the_first_release_get_an_error_kind(tmp_path: Path) -> None:
    # 0.1.0 wrote "failed" for a trial whose worker kept dying; that was the infrastructure's loss.
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(sorted((LEGACY / RESULTS_DIR).glob("*.parquet"))[0])
    rows = table.to_pylist()
    status, error = table.schema.get_field_index("status"), table.schema.get_field_index("error")
    assert "error_kind" not in table.column_names and rows[0]["status"] == "ok"
    (tmp_path / RESULTS_DIR).mkdir()
    for name, (stat, err) in {
        "worker": ("failed", "worker failed after 3 attempt(s): ActorDiedError"),
        "trial": ("failed", "ValueError: nan"),
    }.items():
        changed = table.set_column(status, "status", pa.array([stat])).set_column(error, "error", pa.array([err]))
        pq.write_table(changed.set_column(1, "trial_id", pa.array([name])), tmp_path / RESULTS_DIR / f"{name}.parquet")
    frame = read_results(tmp_path).set_index("trial_id")
    assert frame.loc["worker", ["status", "error_kind"]].tolist() == ["lost", "worker_died"]
    assert frame.loc["trial", ["status", "error_kind"]].tolist() == ["failed", "trial"]
    assert frame[["attempts", "node_id", "hostname"]].isna().all().all()  # not recorded then
