"""No secrets in artefacts: a sweep and an analysis run with cloud credentials and a Ray token in
their environment (fake ones, fresh each run), and none of those values appears in anything they
write or print: rows, the plan, the copied study file, models, Tune's state, Ray's logs of the
sweep's own Ray, the summary, the report and its figures, and both commands' output.

Parquet files are compressed, and models are zips, so both are searched as their readers see them
(decoded tables, unzipped members) as well as byte for byte.
"""

from __future__ import annotations

import contextlib
import io
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from synthetic_results import write_synthetic

from shaprl_ray.store.results import read_results

#: Flags that make ``shaprl analyze`` take seconds (what it writes is the same kind of files).
QUICK_ANALYSIS = ("--folds", "3", "--bootstrap", "20", "--scopes", "pooled")


def fake_secrets() -> dict[str, str]:
    """Credentials as the cloud SDKs (boto3, pyarrow's S3 and Azure file systems) and Ray read them."""
    return {
        "AWS_ACCESS_KEY_ID": "AKIA" + secrets.token_hex(8).upper(),
        "AWS_SECRET_ACCESS_KEY": secrets.token_urlsafe(30),
        "AWS_SESSION_TOKEN": secrets.token_urlsafe(60),
        "AZURE_STORAGE_ACCOUNT_KEY": secrets.token_urlsafe(48),
        "RAY_AUTH_TOKEN": secrets.token_hex(32),  # the sweep's own Ray runs with it
    }


def readable(path: Path) -> Iterator[tuple[str, bytes]]:
    """(where, bytes) of ``path`` as stored and as its reader sees it: a Parquet file's decoded
    rows, a zip's members."""
    data = path.read_bytes()
    yield str(path), data
    if path.suffix == ".parquet":
        # a hidden temporary or a deliberately broken file: its bytes were searched above
        with contextlib.suppress(pa.ArrowInvalid):
            yield f"{path} (rows)", repr(pq.read_table(io.BytesIO(data)).to_pylist()).encode()
    if zipfile.is_zipfile(io.BytesIO(data)):
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            for name in archive.namelist():
                yield f"{path}:{name}", archive.read(name)


def leaks(values: dict[str, str], texts: Iterator[tuple[str, bytes]]) -> list[str]:
    """Where each of ``values`` (name -> secret) appears among ``texts``."""
    return [f"{name} in {where}" for where, data in texts for name, value in values.items() if value.encode() in data]


def files(*folders: Path) -> Iterator[tuple[str, bytes]]:
    for folder in folders:
        for path in sorted(folder.rglob("*")):
            if path.is_file() and not path.is_socket():
                yield from readable(path)


def test_the_search_finds_a_secret_in_a_compressed_row_and_a_zipped_model(tmp_path) -> None:
    secret = {"AWS_SECRET_ACCESS_KEY": fake_secrets()["AWS_SECRET_ACCESS_KEY"]}
    # Within text that compresses (a traceback, say), so that its bytes are coded, not stored.
    text = "Traceback (most recent call last): " * 20 + secret["AWS_SECRET_ACCESS_KEY"]
    table = pa.table({"error": [text]})
    pq.write_table(table, tmp_path / "row.parquet", compression="gzip", write_statistics=False)
    assert secret["AWS_SECRET_ACCESS_KEY"].encode() not in (tmp_path / "row.parquet").read_bytes()  # compressed
    with zipfile.ZipFile(tmp_path / "model.zip", "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("data", text)
    assert secret["AWS_SECRET_ACCESS_KEY"].encode() not in (tmp_path / "model.zip").read_bytes()
    assert sorted(leaks(secret, files(tmp_path))) == [
        f"AWS_SECRET_ACCESS_KEY in {tmp_path / 'model.zip'}:data",
        f"AWS_SECRET_ACCESS_KEY in {tmp_path / 'row.parquet'} (rows)",
    ]


@pytest.mark.slow
def test_sweep_and_analysis_write_no_credential_of_their_environment(write_study, tmp_path) -> None:
    fake = fake_secrets()
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_AUTH_TOKEN_PATH", "RAY_ADDRESS")}
    # The sweep's Ray keeps its session (logs included) in RAY_TMPDIR/ray: a short path of its
    # own, as its sockets' paths must stay under 108 bytes.
    ray_tmp = Path(tempfile.mkdtemp(prefix="shaprl-s-", dir="/tmp"))
    env.update(fake, RAY_TMPDIR=str(ray_tmp), RAY_USAGE_STATS_ENABLED="0")
    study = write_study(
        "secret.toml",
        preset="smoke",
        algorithms=["PPO"],
        tasks=["InvertedPendulum"],
        directions=["mj2pb"],
        configs=1,
        save_models=True,
    )
    out, data, analysis = tmp_path / "sweep", tmp_path / "data", tmp_path / "analysis"
    write_synthetic(data, configs=6, seeds=2, algorithms=("PPO", "SAC"))
    try:
        runs = [
            subprocess.run(
                [sys.executable, "-m", "shaprl_ray", *argv],
                capture_output=True,
                env=env,
                timeout=600,
            )
            for argv in (
                ["sweep", "--study", str(study), "--out", str(out), "--progress", "log"],
                ["analyze", str(data), "--out", str(analysis), *QUICK_ANALYSIS],
            )
        ]
        for run in runs:
            assert run.returncode == 0, run.stderr[-3000:].decode()
        # What was searched: every artefact kind the sweep and the analysis write, and Ray's own logs.
        assert (read_results(out).status == "ok").all() and list((out / "models").glob("*.zip"))
        assert (out / "study.toml").is_file() and (analysis / "summary.json").is_file()
        assert (analysis / "report.html").is_file()
        assert list(ray_tmp.glob("ray/session_*/logs/*"))
        output = [(f"output of shaprl {r.args[3]}", r.stdout + r.stderr) for r in runs]
        assert leaks(fake, iter(output)) == []
        assert leaks(fake, files(out, analysis, ray_tmp)) == []
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)


def test_credentials_in_an_s3_uri_reach_no_row_command_line_or_tune_path(tmp_path, monkeypatch) -> None:
    """pyarrow's ``s3://KEY:SECRET@bucket/...``: the store names the folder without them everywhere,
    and they move to the environment, where pyarrow and the workers of the sweep's own Ray read them."""
    from shaprl_ray.errors import StudyError
    from shaprl_ray.store.results import ResultStore, redact

    fake = fake_secrets()
    key, secret = fake["AWS_ACCESS_KEY_ID"], fake["AWS_SECRET_ACCESS_KEY"]
    for name in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY"):
        monkeypatch.delenv(name, raising=False)
    uri = f"s3://{key}:{secret}@bucket/study?region=us-east-1&endpoint_override=127.0.0.1:9&scheme=http"
    store = ResultStore(uri)
    named = [store.location, store.uri("models", "t.zip"), store.tune_dir, repr(store), store.row_path("t")]
    assert leaks(fake, iter((n, n.encode()) for n in named)) == []
    assert store.uri("models", "t.zip").startswith("s3://bucket/study/models/t.zip?region=us-east-1")
    assert (os.environ["AWS_ACCESS_KEY_ID"], os.environ["AWS_SECRET_ACCESS_KEY"]) == (key, secret)
    # command.txt: the command line that named the URI, redacted
    local = ResultStore(tmp_path)
    local.record_command(["shaprl", "sweep", "--out", uri, f"--storage={uri}"])
    assert leaks(fake, files(tmp_path)) == [] and "s3://***:***@bucket/study" in (tmp_path / "command.txt").read_text()
    assert redact(f"error at {uri} and s3://a:b@c") == f"error at {redact(uri)} and s3://***:***@c"
    # other credentials already in the environment: refused in one line that names neither
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "another")
    with pytest.raises(StudyError, match="differ from AWS_SECRET_ACCESS_KEY") as refused:
        ResultStore(uri)
    assert secret not in str(refused.value) and key not in str(refused.value)
