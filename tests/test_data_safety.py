"""Nothing lost, nothing let in: each test here is one fault a careless operator or a crash can
cause, and what the store does about it now. docs/faq.md's fault table is generated from this
file's tests (their names and the first line of their docstrings)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from synthetic_results import synthetic_rows

from shaprl_ray.errors import StudyError
from shaprl_ray.store import results
from shaprl_ray.store.lease import LOCK_FILE
from shaprl_ray.store.results import CORRUPT_DIR, RESULTS_DIR, ResultStore
from shaprl_ray.store.schema import failed_row
from shaprl_ray.training.lease import FolderLock

FORK = multiprocessing.get_context("fork")


def _rows(n: int = 3) -> list[dict]:
    return synthetic_rows(configs=n, seeds=1, algorithms=("PPO",), contexts=(("Hopper", "mj2pb"),))


def _corrupt(store: ResultStore, trial_id: str, data: bytes) -> None:
    Path(store.row_path(trial_id)).write_bytes(data)


def test_a_row_file_corrupted_twice_keeps_both_copies_in_quarantine(tmp_path: Path) -> None:
    """A row file that goes bad again does not replace the earlier copy in results/.corrupt/."""
    store = ResultStore(tmp_path)
    row = _rows(1)[0]
    store.write_row(row)
    _corrupt(store, row["trial_id"], b"first bad copy, the longer one" * 100)
    assert store.statuses() == {}
    store.write_row(row)
    _corrupt(store, row["trial_id"], b"second")
    assert store.statuses() == {}
    kept = sorted(p.read_bytes() for p in (tmp_path / RESULTS_DIR / CORRUPT_DIR).iterdir())
    assert kept == sorted([b"first bad copy, the longer one" * 100, b"second"])
    assert all(p.name.startswith(row["trial_id"]) for p in (tmp_path / RESULTS_DIR / CORRUPT_DIR).iterdir())


def test_a_quarantined_finished_row_gets_its_attempts_back(tmp_path: Path) -> None:
    """A corrupted finished row's trial runs again: the attempts that made it do not count against the cap."""
    store = ResultStore(tmp_path)
    row = _rows(1)[0]
    for _ in range(3):
        store.begin_attempt(row["trial_id"], {})
    store.write_row({**row, "attempts": 3})
    _corrupt(store, row["trial_id"], b"not parquet")
    assert store.statuses() == {}
    assert store.attempts(row["trial_id"]) == 0


def test_new_folders_are_fsynced_into_their_parents(tmp_path: Path, monkeypatch) -> None:
    """A row written into a fresh folder survives a power cut with its path: each new folder's entry is fsynced."""
    synced: list[str] = []
    real = results._fsync

    def record(path: str) -> None:
        synced.append(path)
        real(path)

    monkeypatch.setattr(results, "_fsync", record)
    store = ResultStore(tmp_path / "new" / "study")
    store.write_row(_rows(1)[0])
    for folder in (tmp_path, tmp_path / "new", tmp_path / "new" / "study"):
        assert str(folder) in synced, f"{folder} not fsynced"


def _write_all(out: str, status: str, trial_ids: list[str], barrier, queue) -> None:
    store = ResultStore(out)
    rows = {r["trial_id"]: r for r in _rows(len(trial_ids))}
    won = []
    barrier.wait()
    for trial_id in trial_ids:
        row = rows[trial_id]
        if status == "failed":
            row = failed_row(row, "ValueError: a second attempt failed")
        if store.write_row(row):
            won.append(trial_id)
    queue.put((status, won))


def test_of_two_live_attempts_the_first_finished_row_stays(tmp_path: Path) -> None:
    """Two processes write ok and failed rows of the same trials at once: each keeps one row, its writer told so."""
    trial_ids = [r["trial_id"] for r in _rows(40)]
    barrier, queue = FORK.Barrier(2), FORK.Queue()
    writers = [
        FORK.Process(target=_write_all, args=(str(tmp_path), status, trial_ids, barrier, queue))
        for status in ("ok", "failed")
    ]
    for w in writers:
        w.start()
    outcome = dict(queue.get(timeout=60) for _ in writers)
    for w in writers:
        w.join(timeout=60)
    statuses = ResultStore(tmp_path).statuses()
    assert len(statuses) == len(trial_ids)
    for trial_id in trial_ids:
        told = [status for status, won in outcome.items() if trial_id in won]
        assert told == [statuses[trial_id]], f"{trial_id}: writers told {told}, the row says {statuses[trial_id]}"


def _lose_until(out: str, row: dict, stop) -> None:
    store = ResultStore(out)
    while not stop.is_set():
        store.write_lost_row(row, "its node died", "node_died")


def test_a_lost_row_racing_a_finished_one_never_replaces_it(tmp_path: Path) -> None:
    """A driver recording a trial's loss again and again while its worker finishes: the finished row survives."""
    store = ResultStore(tmp_path)
    row = {**_rows(1)[0], "provenance": "shaprl-ray"}
    stop = FORK.Event()
    loser = FORK.Process(target=_lose_until, args=(str(tmp_path), row, stop))
    loser.start()
    try:
        for _ in range(40):
            Path(store.row_path(row["trial_id"])).unlink(missing_ok=True)
            store.write_lost_row(row, "its worker died", "worker_died")
            assert store.write_row(row)
            time.sleep(0.01)  # the other process tries to record the loss meanwhile
            assert store.row_status(row["trial_id"]) == "ok"
    finally:
        stop.set()
        loser.join(timeout=60)


def test_a_model_is_fsynced_and_renamed_before_its_row(tmp_path: Path, monkeypatch) -> None:
    """A model zip appears whole under its name, fsynced, before the row that names it is written."""
    store = ResultStore(tmp_path / "study")
    saved = tmp_path / "t.zip"
    saved.write_bytes(b"PK a model")
    # a crash while the zip is written leaves no file under a model's name, and no temporary
    monkeypatch.setattr(results, "_fsync", lambda path: (_ for _ in ()).throw(OSError("power cut")))
    with pytest.raises(OSError, match="power cut"):
        store.put_model(saved, "t")
    monkeypatch.undo()
    assert not list((tmp_path / "study" / "models").glob("*"))
    published = store.put_model(saved, "t", key=b"k" * 32)
    uri = store.model_location(published["model_path"])
    assert published["model_path"] == f"models/{Path(uri).name}"  # relative: a copied folder still names it
    assert Path(uri).read_bytes() == b"PK a model" and Path(uri).parent == tmp_path / "study" / "models"
    assert published["model_sha256"] == hashlib.sha256(b"PK a model").hexdigest() and published["model_seal"]


def test_a_retrain_never_overwrites_an_earlier_model(tmp_path: Path) -> None:
    """Each attempt's zip has a name of its own: a row never names a model another attempt replaced."""
    store = ResultStore(tmp_path / "study")
    first, second = tmp_path / "a.zip", tmp_path / "b.zip"
    first.write_bytes(b"first attempt")
    second.write_bytes(b"second attempt")
    one, two = (store.model_location(store.put_model(saved, "t")["model_path"]) for saved in (first, second))
    assert one != two and Path(one).read_bytes() == b"first attempt"
    assert os.path.basename(one).startswith("t-") and os.path.basename(two).startswith("t-")


HOLD_AND_WRITE = """
import sys, time
sys.path.insert(0, sys.argv[2])
from synthetic_results import synthetic_rows
from shaprl_ray.store.results import ResultStore
from shaprl_ray.study.study import Resources
from shaprl_ray.training.lease import hold_folder

rows = synthetic_rows(configs=400, seeds=1, algorithms=("PPO",), contexts=(("Hopper", "mj2pb"),))
with hold_folder(ResultStore(sys.argv[1]), Resources(), embedded=True, ttl_s=float(sys.argv[3])) as hold:
    writer = ResultStore(sys.argv[1], lease_token=hold.token)
    print("held", flush=True)
    for row in rows:
        writer.write_row(row)
        time.sleep(0.02)
"""


def _holder(tmp_path: Path, ttl_s: float = 120.0) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD_AND_WRITE, str(tmp_path), str(Path(__file__).parent), str(ttl_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stdout.readline() == "held\n", proc.stderr and proc.stderr.read()
    return proc


def test_a_live_driver_with_this_host_name_but_another_pid_namespace_is_refused(tmp_path: Path) -> None:
    """A container's driver (same host name, its PID meaningless here) that holds its lease is not taken over."""
    code = (
        "import sys, time; from shaprl_ray.store.results import ResultStore; "
        "from shaprl_ray.training.lease import FolderLock; "
        "FolderLock(ResultStore(sys.argv[1])).acquire(); print('held', flush=True); time.sleep(600)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout is not None and holder.stdout.readline() == "held\n"
    try:
        lease = json.loads((tmp_path / LOCK_FILE).read_text())
        # what a driver in another PID namespace records: a PID no process of this namespace has
        lease.update(host=socket.gethostname(), pid=2**22 + 7, started=None)
        (tmp_path / LOCK_FILE).write_text(json.dumps(lease))
        with pytest.raises(StudyError, match="another driver is running this folder"):
            FolderLock(ResultStore(tmp_path)).acquire()
    finally:
        holder.kill()
        holder.wait()
    lock = FolderLock(ResultStore(tmp_path)).acquire()  # killed: its flock went with it, taken over at once
    lock.release()


def test_a_driver_whose_lease_is_taken_over_stops_writing_at_once(tmp_path: Path) -> None:
    """A displaced driver (its lease taken over) writes no further row and ends its run within a renewal."""
    holder = _holder(tmp_path, ttl_s=1.0)
    try:
        time.sleep(0.3)
        # another driver takes the folder over (one that saw the lease expire, on another machine)
        lease = json.loads((tmp_path / LOCK_FILE).read_text())
        (tmp_path / LOCK_FILE).write_text(json.dumps({**lease, "host": "elsewhere", "token": "theirs"}))
        at_takeover = len(list((tmp_path / RESULTS_DIR).glob("*.parquet")))
        # It stops by itself, within a renewal (0.25 s); the wait is long because a loaded machine
        # can take seconds to end a process that imported Ray. A driver that did not stop fails
        # below all the same: it would write its remaining rows (8 s of them) and exit 0.
        _, stderr = holder.communicate(timeout=60)
    finally:
        holder.kill()
    assert holder.returncode != 0 and "lease was taken over by another" in stderr, stderr[-2000:]
    assert len(list((tmp_path / RESULTS_DIR).glob("*.parquet"))) <= at_takeover + 1  # the write in flight at most
    assert json.loads((tmp_path / LOCK_FILE).read_text())["token"] == "theirs"  # its release left theirs alone


SMOKE = {"preset": "smoke", "algorithms": ["PPO"], "tasks": ["InvertedPendulum"], "directions": ["mj2pb"]}


def test_a_users_study_file_in_out_is_kept_and_the_sweep_refused(tmp_path: Path) -> None:
    """A study.toml of the user's in --out (with their comments) is never replaced by the resolved study."""
    from shaprl_ray.study.study import parse_study
    from shaprl_ray.training.sweep import plan_of

    mine = '# my notes: why this study\npreset = "smoke"\n'
    (tmp_path / "study.toml").write_text(mine)
    with pytest.raises(StudyError, match=r"holds a study.toml but no plan \(a file of yours\?\)"):
        plan_of(parse_study(SMOKE), ResultStore(tmp_path))
    assert (tmp_path / "study.toml").read_text() == mine
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.toml"]  # nothing half-written


def test_a_study_and_an_import_never_share_a_folder(tmp_path: Path) -> None:
    """A sweep into an import's folder, and an import into a sweep's, are both refused before writing."""
    from synthetic_results import write_synthetic

    from shaprl_ray.errors import DatasetError
    from shaprl_ray.store.importers import import_shap_rlrobo
    from shaprl_ray.study.study import parse_study
    from shaprl_ray.training.sweep import plan_of

    imported = tmp_path / "imported"
    write_synthetic(imported, configs=2, seeds=1, algorithms=("PPO",))
    before = ResultStore(imported).fingerprint()
    with pytest.raises(StudyError, match="holds rows of another dataset"):
        plan_of(parse_study(SMOKE), ResultStore(imported))
    assert ResultStore(imported).fingerprint() == before and not ResultStore(imported).has_plan()

    swept = ResultStore(tmp_path / "swept")
    plan_of(parse_study(SMOKE), swept)
    csvs = tmp_path / "csvs"
    csvs.mkdir()
    (csvs / "combined_Hopper.csv").write_text("not read: the folder is refused first\n")
    with pytest.raises(DatasetError, match="a sweep's folder"):
        import_shap_rlrobo(csvs, swept.location)
    assert swept.row_files() == []


@pytest.mark.parametrize(
    "argv, message",
    [
        (["sweep", "--study", "smoke", "--out", "{file}"], "--out {file}: is a file, not a folder"),
        (["sweep", "--study", "smoke", "--out", "{file}/below"], "--out {file}/below: lies below the file {file}"),
        (["analyze", "{tmp}/data", "--out", "{file}"], "--out {file}: is a file, not a folder"),
        (["import", "shap-rlrobo", "{tmp}", "--out", "{file}/x"], "lies below the file {file}"),
        (["sweep", "--study", "smoke", "--out", ""], "--out is empty"),
        (["sweep", "--study", "smoke", "--out", "{tmp}/o", "--max-concurrent", "0"], "must be at least 1, got 0"),
        (["sensitivity", "{file}", "--trust-model", "--episodes", "0", "--task", "Hopper"], "must be at least 1"),
        (["sensitivity", "{file}", "--trust-model", "--task", "Hopper", "--engine", "mujoco"], "not an SB3 model zip"),
        (["plan", "{tmp}/latin1.toml"], "latin1.toml: not UTF-8 text"),
    ],
)
def test_a_bad_path_or_value_is_one_line_exit_2_and_nothing_written(tmp_path: Path, capsys, argv, message) -> None:
    """--out a file, below a file or empty; --max-concurrent 0; --episodes 0; a non-zip model; a non-UTF-8 study."""
    from shaprl_ray.cli import main

    (tmp_path / "a-file").write_text("mine")
    (tmp_path / "latin1.toml").write_bytes('preset = "smoke"\nname = "\xe9t\xe9"\n'.encode("latin-1"))
    before = sorted(tmp_path.rglob("*"))
    fill = {"file": str(tmp_path / "a-file"), "tmp": str(tmp_path)}
    code: int | str | None
    try:
        code = main([a.format(**fill) for a in argv])
    except SystemExit as exc:  # argparse's refusal: one line, exit 2
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and message.format(**fill) in err and len(err.strip().splitlines()) == 1, err
    assert sorted(tmp_path.rglob("*")) == before


def test_a_corrupted_stored_study_is_one_line(tmp_path: Path) -> None:
    """A stored study.toml that is not UTF-8 (a disk that lied) is refused naming the file, not a traceback."""
    from shaprl_ray.study.study import parse_study
    from shaprl_ray.training.sweep import plan_of

    folder = tmp_path / "deliberately-invalid"  # conftest's schema check of every study.toml skips it
    store = ResultStore(folder)
    plan_of(parse_study(SMOKE), store)
    (folder / "study.toml").write_bytes(b"\xff\xfe garbage")
    with pytest.raises(StudyError, match=r"study.toml: not UTF-8 text \(byte 0\): the stored study is corrupted"):
        plan_of(parse_study(SMOKE), store)
    (folder / "study.toml").write_text("configs = [unclosed")
    with pytest.raises(StudyError, match=r"study.toml: cannot parse"):
        plan_of(parse_study(SMOKE), store)


def test_a_job_with_a_relative_out_is_refused_before_any_connection(monkeypatch, capsys) -> None:
    """jobs/sweep.py with a relative --out, and with no Ray reachable: one line, exit 2."""
    import ray

    from shaprl_ray import cli
    from shaprl_ray.training.cluster import connect_ray

    def unreachable(*args, **kwargs):
        raise ConnectionError("Could not find any running Ray instance.\nPlease specify the one to connect to.")

    monkeypatch.setattr(ray, "init", unreachable)
    monkeypatch.setattr(ray, "is_initialized", lambda: False)  # as in a fresh process, whatever earlier tests started
    monkeypatch.delenv(cli.RAY_JOB_ENV, raising=False)
    assert cli.job_main("sweep", ["--study", "smoke", "--out", "runs/x"]) == 2
    assert "a relative path in a Ray job" in capsys.readouterr().err
    with pytest.raises(StudyError, match=r"--address auto: no Ray cluster reachable \(Could not find any running"):
        connect_ray("auto", quiet=True)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"PPO": {"batch_size": "64"}}, "sb3.PPO.batch_size: expected an integer, like its default 64; got '64'"),
        ({"PPO": {"n_epochs": -3}}, "sb3.PPO.n_epochs: expected at least 1, got -3"),
        ({"PPO": {"max_grad_norm": "big"}}, "sb3.PPO.max_grad_norm: expected a finite number"),
        ({"SAC": {"optimize_memory_usage": 1}}, "sb3.SAC.optimize_memory_usage: expected true or false"),
    ],
)
def test_a_bad_sb3_override_is_refused_before_anything_trains(overrides: dict, message: str) -> None:
    """An [sb3.*] value every trial would fail on (a string for an integer, a negative count) is one line."""
    from shaprl_ray.study.study import parse_study

    with pytest.raises(StudyError, match=re.escape(message)):
        parse_study({**SMOKE, "algorithms": list(overrides), "sb3": overrides})
    assert parse_study({**SMOKE, "sb3": {"PPO": {"n_epochs": 3, "max_grad_norm": 1}}}).sb3["PPO"]["n_epochs"] == 3


def test_a_folder_without_hard_links_is_refused_in_one_line(tmp_path: Path, monkeypatch) -> None:
    """On a mount without hard links (gcsfuse, SMB) a create-only write is one line, nothing left behind."""
    import errno

    def no_links(source: str, target: str) -> None:
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "link", no_links)
    store = ResultStore(tmp_path / "study")
    (tmp_path / "model.zip").write_bytes(b"PK")
    with pytest.raises(StudyError, match="has no hard links"):
        store.acquire_lock({"host": "h"})
    with pytest.raises(StudyError, match="has no hard links"):
        store.put_model(tmp_path / "model.zip", "t")
    assert not [p for p in (tmp_path / "study").rglob("*") if p.is_file() and not p.name.startswith(".driver")]


@pytest.mark.slow
def test_a_disk_that_cannot_take_the_model_loses_the_attempt_instead_of_failing_the_trial(tmp_path: Path) -> None:
    """A model save that fails on the disk raises (Tune retries; the row is lost, io), never a failed row."""
    from shaprl_ray.study.plan import plan_row
    from shaprl_ray.training.failures import error_kind
    from shaprl_ray.training.trial import run_trial

    (tmp_path / "a-file").write_text("")
    row = plan_row(
        "disk",
        "PPO",
        "InvertedPendulum",
        "mj2pb",
        {"learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2, "n_steps": 128},
        seed=0,
        train_steps=128,
        eval_episodes=1,
    )
    with pytest.raises(OSError) as raised:
        run_trial(row, model_dir=tmp_path / "a-file" / "models")
    assert error_kind(raised.value) == "io"


@pytest.mark.slow
def test_a_driver_killed_at_random_ten_times_loses_and_corrupts_nothing(tmp_path: Path, write_study) -> None:
    """SIGKILL of the driver at 10 random moments in a row, then a run to the end: every planned
    trial has exactly one row, every ok row is the bytes of its first write, every model loads."""
    import hashlib
    import random
    import signal

    from shaprl_ray.store.results import read_results
    from shaprl_ray.study.plan import build_plan
    from shaprl_ray.study.study import load_study
    from shaprl_ray.training.policy_sensitivity import load_model

    study = write_study(
        "chaos.toml",
        preset="smoke",
        algorithms=["PPO"],
        tasks=["InvertedPendulum"],
        directions=["mj2pb"],
        configs=6,
        train_steps=128,
        eval_episodes=1,
        save_models=True,
    )
    out = tmp_path / "out"
    command = [sys.executable, "-m", "shaprl_ray", "sweep", "--study", str(study), "--out", str(out)]
    command += ["--progress", "off", "--max-attempts", "30"]
    first: dict[str, str] = {}  # row file -> SHA-256 of the first ok bytes seen

    def record_ok_rows() -> None:
        store = ResultStore(out)
        for trial_id, status in store.statuses().items():
            if status == "ok":
                digest = hashlib.sha256(Path(store.row_path(trial_id)).read_bytes()).hexdigest()
                assert first.setdefault(trial_id, digest) == digest, f"{trial_id}: its ok row changed"

    rng = random.Random(25)
    for _ in range(10):
        driver = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(rng.uniform(0.5, 8.0))
            os.kill(driver.pid, signal.SIGKILL)
            driver.wait()
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(driver.pid, signal.SIGKILL)  # what is left of the killed run's Ray
        if out.exists():
            record_ok_rows()
    final = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert final.returncode == 0, final.stderr[-3000:]
    record_ok_rows()
    frame = read_results(out)
    planned = sorted(r["trial_id"] for r in build_plan(load_study(study)))
    assert sorted(frame.trial_id) == planned and frame.trial_id.is_unique and (frame.status == "ok").all()
    assert sorted(p.stem for p in (out / RESULTS_DIR).glob("*.parquet")) == planned  # one file each
    for path in frame.model_path:  # whole, and sealed by this user's sweep
        assert load_model(ResultStore(out).model_location(path), study_dir=out) is not None
    assert not list((out / RESULTS_DIR).glob(".*.tmp"))  # a killed write leaves no temporary as a row


def test_a_copied_study_folder_still_names_and_loads_its_models(tmp_path: Path) -> None:
    """Rows name their models relative to the study folder: a copy of the folder is watched and measured as it is."""
    import shutil

    from test_policy_sensitivity import _study_with_model

    from shaprl_ray.training.policy_sensitivity import load_model, study_row_of_model

    model = _study_with_model(tmp_path / "study")
    shutil.copytree(tmp_path / "study", tmp_path / "copy")
    shutil.rmtree(tmp_path / "study")
    copied = tmp_path / "copy" / model.relative_to(tmp_path / "study")
    assert study_row_of_model(copied, tmp_path / "copy")["trial_id"] == "t-s0"
    assert load_model(copied, study_dir=tmp_path / "copy") is not None


def test_a_summary_not_utf8_or_from_a_newer_version_is_one_line(tmp_path: Path) -> None:
    """A summary.json that is not UTF-8 is one line; one of a newer schema says to upgrade shaprl-ray, not to rerun."""
    from shaprl_ray.analysis.summary import SCHEMA_VERSION, SUMMARY_FILE, read_summary
    from shaprl_ray.errors import ShaprlError

    folder = tmp_path / "deliberately-invalid"
    folder.mkdir()
    (folder / SUMMARY_FILE).write_bytes(b'{"schema_version": "\xff"}')
    with pytest.raises(ShaprlError, match="not JSON"):
        read_summary(folder)
    (folder / SUMMARY_FILE).write_text(json.dumps({"schema_version": SCHEMA_VERSION + 1}))
    with pytest.raises(ShaprlError, match="written by a newer shaprl-ray than this one") as refused:
        read_summary(folder)
    assert "analyze again" not in str(refused.value)


def test_a_refused_analysis_leaves_no_empty_shap_folder(tmp_path: Path, capsys) -> None:
    """An analysis refused for its data (too few configurations) exits 2 and leaves no shap/ folder behind."""
    from synthetic_results import write_synthetic

    from shaprl_ray.cli import main

    write_synthetic(tmp_path / "data", configs=2, seeds=1, algorithms=("PPO",))
    assert main(["analyze", str(tmp_path / "data"), "--out", str(tmp_path / "analysis")]) == 2
    assert "no scope can be fitted" in capsys.readouterr().err
    assert not (tmp_path / "analysis" / "shap").exists()
