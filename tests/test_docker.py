"""docker/Dockerfile and .dockerignore: what can be checked by reading them, then the image itself.

The first tests read the files: every install comes from the lock, the runtime stage is lean, the
user is not root, every copied file reaches the build context, the default command is one the CLI
accepts. The image tests build the image with podman (docker/image.py) and run it: the main job
as the image's user with runs/ bind-mounted, its packages against the lock, and a two-node Ray
cluster of two containers running the smoke study through ``ray job submit``. They build a 3 GB
image, so they run in CI's image stage (.ci/image sets SHAPRL_IMAGE_STAGE=1) and skip, with the
reason, elsewhere or where podman cannot run.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import secrets
import shlex
import subprocess
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import pandas as pd
import pytest
from packaging.utils import canonicalize_name

from shaprl_ray.cli import build_parser
from shaprl_ray.store.results import read_results

REPO = Path(__file__).resolve().parents[1]
DOCKERFILE = REPO / "docker" / "Dockerfile"
DOCKERIGNORE = REPO / ".dockerignore"
LOCK = REPO / "requirements" / "lock.txt"
LOCK_DEV = REPO / "requirements" / "lock-dev.txt"


class PipInstall(NamedTuple):
    """The parts of one ``pip install`` command line that decide what gets installed."""

    constraints: tuple[str, ...]
    editables: tuple[str, ...]
    requirements: tuple[str, ...]


def pip_words(command: str) -> list[str]:
    """The words after ``pip install`` in one shell command, redirections left out."""
    words = [w for w in shlex.split(command) if not re.match(r"\d*[<>]", w)]
    return words[words.index("install", words.index("pip")) + 1 :]


def pip_install_spec(command: str) -> PipInstall:
    """Parse one shell command ``... pip install [options] [-e target] [requirements]``."""
    words = pip_words(command)
    constraints: list[str] = []
    editables: list[str] = []
    requirements: list[str] = []
    takes_value = {
        "-c": constraints,
        "--constraint": constraints,
        "-e": editables,
        "--editable": editables,
        "-r": requirements,
        "--requirement": requirements,
    }
    valued_options = {"-i", "--index-url", "--extra-index-url", "-f", "--find-links"}
    i = 0
    while i < len(words):
        word = words[i]
        if word in takes_value:
            takes_value[word].append(words[i + 1])
            i += 1
        elif word in valued_options:
            i += 1
        elif not word.startswith("-"):
            requirements.append(word)
        i += 1
    return PipInstall(tuple(constraints), tuple(editables), tuple(requirements))


def makefile_commands() -> list[str]:
    """The shell commands of the Makefile's venv rule, as make expands them (``make -n``)."""
    venv = "/nonexistent-venv"
    listing = subprocess.run(
        ["make", "-n", "-B", f"VENV={venv}", f"{venv}/.installed"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout
    commands = []
    for part in re.split(r"&&|\|\||;|\n", listing.replace("\\\n", " ")):
        part = part.strip(" {}")
        if part:
            commands.append(part)
    return commands


def makefile_pip_installs() -> list[PipInstall]:
    return [pip_install_spec(cmd) for cmd in makefile_commands() if "pip install" in cmd]


def makefile_install() -> PipInstall:
    """The project install of the Makefile's venv rule (the line ``make test`` and CI run)."""
    installs = [p for p in makefile_pip_installs() if p.editables]
    assert len(installs) == 1, installs
    return installs[0]


def dockerfile_instructions(path: Path = DOCKERFILE) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) in order, continuation lines joined and comments dropped."""
    out, current = [], ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.endswith("\\"):
            current += line[:-1] + " "
            continue
        op, _, args = (current + line).partition(" ")
        out.append((op.upper(), args.strip()))
        current = ""
    return out


def stage_of(index: int) -> str:
    """The name of the build stage instruction INDEX belongs to ('' before the first FROM)."""
    name = ""
    for i, (op, args) in enumerate(dockerfile_instructions()):
        if i > index:
            break
        if op == "FROM":
            words = args.split()
            name = words[2] if len(words) >= 3 and words[1].upper() == "AS" else words[0]
    return name


def run_commands() -> list[tuple[int, str]]:
    """(instruction index, one shell command) of every RUN, split at ``&&``, ``||`` and ``;``."""
    return [
        (i, part.strip())
        for i, (op, args) in enumerate(dockerfile_instructions())
        if op == "RUN"
        for part in re.split(r"&&|\|\||;", args)
        if part.strip()
    ]


def dockerfile_pip_installs() -> list[tuple[int, str, PipInstall]]:
    return [(i, cmd, pip_install_spec(cmd)) for i, cmd in run_commands() if "pip install" in cmd]


def copies(from_context: bool = True) -> list[tuple[int, list[str], str]]:
    """(instruction index, sources, destination) of every COPY/ADD from the build context
    (or, with ``from_context=False``, from another stage)."""
    out = []
    for i, (op, args) in enumerate(dockerfile_instructions()):
        if op in ("COPY", "ADD"):
            words = json.loads(args) if args.startswith("[") else shlex.split(args)
            if any(w.startswith("--from") for w in words) == from_context:
                continue
            words = [w for w in words if not w.startswith("--")]
            out.append((i, words[:-1], words[-1]))
    return out


def _pattern(pattern: str) -> re.Pattern[str]:
    """A .dockerignore pattern as a regex over context-relative paths (Go's filepath.Match + ``**``)."""
    regex, i = "", 0
    while i < len(pattern):
        if pattern.startswith("**/", i):
            regex, i = regex + "(?:.*/)?", i + 3
        elif pattern.startswith("**", i):
            regex, i = regex + ".*", i + 2
        elif pattern[i] == "*":
            regex, i = regex + "[^/]*", i + 1
        elif pattern[i] == "?":
            regex, i = regex + "[^/]", i + 1
        else:
            regex, i = regex + re.escape(pattern[i]), i + 1
    return re.compile(regex + "(?:/.*)?")  # an excluded directory excludes everything under it


def dockerignored(path: str) -> bool:
    """Whether Docker leaves PATH (relative to the repository root) out of the build context."""
    excluded = False
    for line in DOCKERIGNORE.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        negate = line.startswith("!")
        pattern = line[1:] if negate else line
        if _pattern(pattern.strip("/")).fullmatch(path):
            excluded = not negate  # the last matching line decides
    return excluded


def repo_files() -> list[str]:
    """Files git would commit: tracked plus untracked-but-not-ignored."""
    listing = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return [f for f in listing.splitlines() if (REPO / f).is_file()]


def lock_pins(path: Path) -> dict[str, str]:
    """{canonical name: version} of a lock file's ``name==version`` lines."""
    pins: dict[str, str] = {}
    for line in path.read_text().splitlines():
        match = re.match(r"([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)", line)
        if match:
            pins[canonicalize_name(match.group(1))] = match.group(2)
    return pins


# --- the files --------------------------------------------------------------------------------


def test_every_makefile_install_comes_from_the_dev_lock() -> None:
    installs = makefile_pip_installs()
    assert installs and all(p.constraints == ("requirements/lock-dev.txt",) for p in installs), installs
    assert makefile_install().editables == (".[dev,jax,contrib]",)  # the JAX learners, sb3-contrib and their tests too
    # pip itself, then torch's build (pip's own indexes, else PyTorch's), then the project.
    torch = [p.requirements for p in installs if any(r.startswith("torch==") for r in p.requirements)]
    release = lock_pins(LOCK_DEV)["torch"]
    assert torch and all(r == (f"torch=={release}+cpu",) for r in torch), torch
    fallback = [cmd for cmd in makefile_commands() if "--extra-index-url" in cmd]
    assert len(fallback) == 1 and "https://download.pytorch.org/whl/cpu" in fallback[0]


def test_torch_build_is_a_choice_of_the_makefile() -> None:
    venv = "/nonexistent-venv"
    listing = subprocess.run(
        ["make", "-n", "-B", f"VENV={venv}", "TORCH=cu126", f"{venv}/.installed"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "torch==2.13.0+cu126" in listing and "https://download.pytorch.org/whl/cu126" in listing


def test_image_installs_come_from_the_runtime_lock_without_a_cache() -> None:
    installs = dockerfile_pip_installs()
    assert installs
    for _, cmd, spec in installs:
        assert "--no-cache-dir" in pip_words(cmd), cmd  # no pip cache in any layer
        assert "[dev]" not in cmd and "lock-dev" not in cmd, cmd  # no dev extras in the image
        assert (
            spec.constraints == ("requirements/lock.txt",)
            or "--no-deps" in pip_words(cmd)
            or spec.requirements == ("requirements/lock.txt",)
        ), cmd
    build = [spec for i, _, spec in installs if stage_of(i) == "build"]
    assert PipInstall((), (), ("requirements/lock.txt",)) in build
    # The runtime stage installs only the project itself; its dependencies are the build stage's venv.
    runtime = [(cmd, spec) for i, cmd, spec in installs if stage_of(i) == "runtime"]
    assert [spec.editables for _, spec in runtime] == [(".",)] and "--no-deps" in pip_words(runtime[0][0])
    assert any(
        sources == ["/home/shaprl/venv"] for i, sources, _ in copies(from_context=False) if stage_of(i) == "runtime"
    )


def test_build_arguments_default_to_what_a_user_elsewhere_wants() -> None:
    instructions = dockerfile_instructions()
    args = {a.split("=", 1)[0]: a.split("=", 1)[1] for op, a in instructions if op == "ARG" and "=" in a}
    assert args["BASE_IMAGE"] == "python:3.11-slim"
    assert args["TORCH"] == "cpu" and args["TORCH_INDEX"] == "https://download.pytorch.org/whl/${TORCH}"
    froms = [a for op, a in instructions if op == "FROM"]
    assert froms[0].startswith("${BASE_IMAGE} ")
    assert [f.split()[-1] for f in froms] == ["base", "build", "runtime"]  # the last stage is the image
    torch = [cmd for _, cmd, _ in dockerfile_pip_installs() if "torch==" in cmd]
    assert len(torch) == 1 and '+${TORCH}"' in torch[0] and "--find-links /tmp/wheels" in torch[0]


def test_what_the_installs_need_is_copied_before_them() -> None:
    installs = dockerfile_pip_installs()
    lock_at = next(i for i, _, spec in installs if "requirements/lock.txt" in spec.constraints + spec.requirements)
    project_at = next(i for i, _, spec in installs if spec.editables)

    def copied_before(at: int) -> set[str]:
        """What the stage of instruction AT copied from the build context before it."""
        return {
            Path(s).as_posix() for i, sources, _ in copies() if i < at and stage_of(i) == stage_of(at) for s in sources
        }

    readme = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["readme"]
    assert {"requirements/lock.txt", "docker/wheels"} <= copied_before(lock_at)
    assert {"pyproject.toml", readme, "shaprl_ray", "jobs"} <= copied_before(project_at)


def test_user_is_not_root_from_before_entrypoint_and_cmd() -> None:
    instructions = dockerfile_instructions()
    ops = [op for op, _ in instructions]
    users = [(i, args) for i, (op, args) in enumerate(instructions) if op == "USER" and stage_of(i) == "runtime"]
    assert users, "no USER in the image's stage: the container would run as root"
    last_at, user = users[-1]
    assert user.split(":")[0] not in ("root", "0")
    assert last_at < ops.index("ENTRYPOINT") and last_at < ops.index("CMD")
    created = [cmd for i, cmd in run_commands() if stage_of(i) == "base" and cmd.startswith("useradd")]
    assert created and shlex.split(created[0])[-1] == user
    env = " ".join(args for op, args in instructions if op == "ENV")
    assert re.search(rf"HOME=/home/{user}\b", env)  # Ray's launcher reads HOME from the image


def test_launcher_tools_are_installed_and_apt_leaves_no_lists() -> None:
    # Ray's cluster launcher rsyncs its bootstrap files into the container and the head's
    # autoscaler ssh-es to the workers from inside it.
    runs = [args for i, (op, args) in enumerate(dockerfile_instructions()) if op == "RUN" and "apt-get install" in args]
    assert len(runs) == 1 and {"rsync", "openssh-client"} <= set(runs[0].split())
    assert "--no-install-recommends" in runs[0] and "rm -rf /var/lib/apt/lists/*" in runs[0]


def test_copied_files_exist_and_reach_the_build_context() -> None:
    files = repo_files()
    sources = [s for _, srcs, _ in copies() for s in srcs]
    assert sources
    for source in sources:
        assert (REPO / source).exists(), source
        assert not dockerignored(source.rstrip("/")), source
        under = [f for f in files if f == source or f.startswith(source.rstrip("/") + "/")]
        assert under, f"{source}: no files"
        assert not [f for f in under if dockerignored(f)], source
    # A wheel put into docker/wheels/ for a build reaches it (and git never takes it).
    assert not dockerignored("docker/wheels/torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl")
    ignored = subprocess.run(
        ["git", "check-ignore", "-q", "docker/wheels/torch-2.13.0+cpu-cp311-cp311-linux_x86_64.whl"], cwd=REPO
    )
    assert ignored.returncode == 0


def test_dockerignore_keeps_local_state_out() -> None:
    for path in (
        ".venv/bin/python",
        ".git/HEAD",
        "runs/demo/summary.json",
        "shaprl_ray/__pycache__/cli.cpython-311.pyc",
        "shaprl_ray.egg-info/PKG-INFO",
    ):
        assert dockerignored(path), path
    for path in (
        "shaprl_ray/cli.py",
        "shaprl_ray/study/presets/smoke.toml",
        "pyproject.toml",
        "jobs/sweep.py",
        "requirements/lock.txt",
    ):
        assert not dockerignored(path), path


def test_default_command_is_a_cli_command_writing_under_home() -> None:
    instructions = dict(dockerfile_instructions())
    entrypoint, cmd = json.loads(instructions["ENTRYPOINT"]), json.loads(instructions["CMD"])
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert entrypoint == ["shaprl"] and scripts["shaprl"] == "shaprl_ray.cli:main"
    args = build_parser().parse_args(cmd)
    assert args.command in ("demo", "sweep") and args.study == "smoke"
    user = instructions["USER"]
    assert Path(args.out).is_absolute() and Path(args.out).is_relative_to(f"/home/{user}")


# --- the image --------------------------------------------------------------------------------


def _script_module(name: str, path: Path) -> Any:
    """A script of the repository that is not part of the package, loaded from its path."""
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


image_tool = _script_module("shaprl_docker_image", REPO / "docker" / "image.py")
# The benchmarks' result writer, for the image stage's figures (machine and load recorded with them).
bench_common = _script_module("shaprl_bench_common", REPO / "benchmarks" / "_common.py")

IMAGE_USER_UID = 1000  # the Dockerfile's useradd --uid
# Past pyproject's per-test 900 s: the first image test also builds the image (its module fixture).
IMAGE_TEST_TIMEOUT_S = 3600
IN_IMAGE_RUNS = "/home/shaprl/runs"
WRITE_RESULTS = os.environ.get("SHAPRL_IMAGE_RESULTS") == "1"  # the image stage writes benchmarks/results/image.json

_figures: dict[str, Any] = {}


def _podman_run(
    image: str, *argv: str, timeout: float = 300, check: bool = True, options: tuple[str, ...] = ()
) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        [*image_tool.podman(), "run", "--rm", *image_tool.ulimits(), *options, image, *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check:
        assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]
    return done


def _sh(image: str, script: str, **kwargs) -> subprocess.CompletedProcess[str]:
    """SCRIPT in bash inside IMAGE, past its shaprl entrypoint (as cluster.yaml's launcher runs it)."""
    return _podman_run(image, "bash", "-c", script, options=("--entrypoint=", *kwargs.pop("options", ())), **kwargs)


def host_runs(folder: Path) -> tuple[list[str], int]:
    """Make FOLDER writable by the image's user; (podman options, uid its files get on the host).

    Rootful podman (root, as in CI) maps no uids: the container's uid 1000 is the host's 1000, so
    the folder is handed to uid 1000 and what the container writes there is owned by 1000, which
    root reads and removes anyway. Rootless podman maps the caller to the container's root by
    default; ``--userns=keep-id:uid=1000,gid=1000`` maps the caller onto the image's user instead,
    so what it writes is the caller's own on the host.
    """
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() == 0:
        os.chown(folder, IMAGE_USER_UID, IMAGE_USER_UID)
        return [], IMAGE_USER_UID
    return [f"--userns=keep-id:uid={IMAGE_USER_UID},gid={IMAGE_USER_UID}"], os.getuid()


@pytest.fixture(scope="module")
def image() -> Iterator[str]:
    """The image, built once for the module (or SHAPRL_IMAGE, already built)."""
    problem = image_tool.podman_problem()
    if problem:
        pytest.skip(f"podman cannot run here: {problem}")
    if os.environ.get("SHAPRL_IMAGE_STAGE") != "1":
        pytest.skip(
            "builds and runs the 3 GB image (about 10 min): CI's image stage runs it "
            "(.ci/image, or SHAPRL_IMAGE_STAGE=1)"
        )
    machine = bench_common.machine_info()  # the load at the start, before the build
    tag = os.environ.get("SHAPRL_IMAGE")
    if not tag:
        base = os.environ.get("SHAPRL_BASE_IMAGE")
        if not base:
            start = time.monotonic()
            base = image_tool.make_base()
            _figures["base_s"] = round(time.monotonic() - start, 1)
        start = time.monotonic()
        tag = image_tool.build(image_tool.IMAGE, base, os.environ.get("SHAPRL_TORCH_INDEX"))
        _figures["build_s"] = round(time.monotonic() - start, 1)
        _figures["base_image"] = base
    _figures["image"] = tag
    _figures["size_bytes"] = image_tool.image_size(tag)
    yield tag
    if WRITE_RESULTS:
        _write_figures(machine)


def _write_figures(machine: dict[str, Any]) -> Path:
    """benchmarks/results/image.json, through the benchmarks' own writer (machine and load with it)."""
    podman = subprocess.run(
        [*image_tool.podman(), "version", "--format", "{{.Client.Version}}"], capture_output=True, text=True
    ).stdout.strip()
    figures = {"size_gb": round(int(_figures["size_bytes"]) / 1e9, 2), **_figures}
    if os.environ.get("SHAPRL_IMAGE_SETUP_S"):  # .ci/image's apt installs, timed there
        figures["setup_s"] = float(os.environ["SHAPRL_IMAGE_SETUP_S"])
    setup = {
        "what": "CI's image stage (.ci/image): docker/Dockerfile built once with podman, the main job run in "
        "it, its packages compared with the lock, the smoke study on a two-container Ray cluster",
        "podman": podman,
        "seconds": "base_s: debootstrap + import; build_s: podman build; demo_s: shaprl demo in the image; "
        "cluster_up_s: both nodes alive; cluster_smoke_s: ray job submit of the smoke study to its end",
    }
    return bench_common.write_result(
        "image", {"benchmark": "image", "machine": machine, "setup": setup, "figures": figures}
    )


@pytest.mark.slow
@pytest.mark.timeout(IMAGE_TEST_TIMEOUT_S)
def test_image_holds_exactly_the_runtime_lock_and_nothing_to_throw_away(image: str) -> None:
    freeze = _podman_run(
        image, "-m", "pip", "freeze", "--all", "--exclude-editable", options=("--entrypoint", "python")
    ).stdout
    installed = {canonicalize_name(n): v for n, v in (line.split("==", 1) for line in freeze.split())}
    expected = {**lock_pins(LOCK), "torch": lock_pins(LOCK)["torch"] + "+cpu"}  # the CPU build by default
    assert installed == expected  # no dev extras, nothing unlocked
    checks = _sh(
        image,
        "id -u; command -v rsync ssh ray; python -c 'import shaprl_ray; print(shaprl_ray.__file__)'; "
        "ls -A /tmp; ls -d ~/.cache /root/.cache /etc/pip.conf 2>/dev/null || true",
        options=("--user", "0"),
    ).stdout.split()
    assert checks[1:4] == ["/usr/bin/rsync", "/usr/bin/ssh", "/home/shaprl/venv/bin/ray"]
    assert checks[4] == "/home/shaprl/shaprl-ray/shaprl_ray/__init__.py"  # editable, where cluster.yaml mounts
    assert checks[5:] == []  # no wheels, pip caches or build-time configuration left behind
    assert _sh(image, "id -u").stdout.strip() == str(IMAGE_USER_UID)


@pytest.mark.slow
@pytest.mark.timeout(IMAGE_TEST_TIMEOUT_S)
def test_demo_writes_its_report_to_the_host_as_the_images_user(image: str, tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    options, owner = host_runs(runs)
    start = time.monotonic()
    demo = _podman_run(image, timeout=1200, options=("-v", f"{runs}:{IN_IMAGE_RUNS}", *options))  # its default command
    _figures["demo_s"] = round(time.monotonic() - start, 1)
    report = runs / "demo" / "analysis" / "report.html"
    assert f"report: {IN_IMAGE_RUNS}/demo/analysis/report.html" in demo.stdout, demo.stdout[-2000:]
    assert report.is_file() and "<html" in report.read_text()[:2000].lower()
    assert report.stat().st_uid == owner and (runs / "demo" / "results").stat().st_uid == owner
    rows = read_results(runs / "demo" / "results")  # one final row per trial; checkpoints aside
    plan = pd.read_parquet(runs / "demo" / "plan.parquet")
    assert sorted(rows.trial_id) == sorted(plan.trial_id) and (rows.status == "ok").all()
    assert read_results(runs / "demo" / "results", budget="all").budget.nunique() > 1, "no learning curves"


def _exec(container: str, *argv: str, timeout: float = 120, check: bool = True) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        [*image_tool.podman(), "exec", container, *argv], capture_output=True, text=True, timeout=timeout
    )
    if check:
        assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]
    return done


def _wait(what: str, ready, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not ready():
        assert time.monotonic() < deadline, f"{what}: not within {timeout:.0f} s"
        time.sleep(2)


ALIVE_NODES = (
    "import json, ray; ray.init(address='auto', logging_level='ERROR'); "
    "print(json.dumps(sorted(n['NodeID'] for n in ray.nodes() if n['Alive'])))"
)
JOB_STATUS = (
    "import sys; from ray.job_submission import JobSubmissionClient; "
    "print(JobSubmissionClient('http://127.0.0.1:8265').get_job_status(sys.argv[1]).value)"
)
# How many calls of Tune's trainables' train() (one a trial here) each node ran: actor tasks
# named after the trainable (`<trainable>.train`).
TRAIN_TASK_NODES = (
    "import collections, json; from ray.util.state import list_tasks; "
    "tasks = list_tasks(address='http://127.0.0.1:8265', filters=[('type', '=', 'ACTOR_TASK')], "
    "detail=True, limit=10000); "
    "print(json.dumps(collections.Counter(t.node_id for t in tasks if t.name.endswith('.train'))))"
)


@pytest.mark.slow
@pytest.mark.timeout(IMAGE_TEST_TIMEOUT_S)
def test_two_container_ray_cluster_runs_the_smoke_study(image: str, tmp_path: Path) -> None:
    """A head and a worker container of the image on a podman network, as cluster.yaml's nodes.

    Ray's token authentication on (Ray's default): one token, given to both nodes and to the
    submitting client through RAY_AUTH_TOKEN, as ``ray up`` ships ~/.ray/auth_token to its nodes.
    """
    suffix = secrets.token_hex(4)
    network, head, worker = f"shaprl-test-{suffix}", f"shaprl-head-{suffix}", f"shaprl-worker-{suffix}"
    runs = tmp_path / "runs"
    options, owner = host_runs(runs)
    env = [
        "-e",
        "RAY_AUTH_MODE=token",
        "-e",
        f"RAY_AUTH_TOKEN={secrets.token_hex(32)}",
        "-e",
        "RAY_USAGE_STATS_ENABLED=0",
    ]
    # One CPU each, so the 2-core machine's trials spread over both nodes; a small object store
    # in a /dev/shm sized for it (podman's default /dev/shm is 64 MB).
    node = [
        *image_tool.ulimits(),
        "--network",
        network,
        "--shm-size=256m",
        "-v",
        f"{runs}:{IN_IMAGE_RUNS}",
        *options,
        *env,
        "--entrypoint=",
        image,
    ]
    ray_start = "ray start --block --num-cpus=1 --object-store-memory=100000000 --disable-usage-stats"
    out = f"{IN_IMAGE_RUNS}/cluster-smoke"
    podman = image_tool.podman()
    subprocess.run([*podman, "network", "create", network], check=True, capture_output=True, timeout=60)
    try:
        start = time.monotonic()
        subprocess.run(
            [
                *podman,
                "run",
                "-d",
                "--name",
                head,
                "--network-alias",
                "head",
                *node,
                "bash",
                "-c",
                f"{ray_start} --head --port=6379 --dashboard-host=0.0.0.0",
            ],
            check=True,
            capture_output=True,
            timeout=120,
        )
        subprocess.run(
            [*podman, "run", "-d", "--name", worker, *node, "bash", "-c", f"{ray_start} --address=head:6379"],
            check=True,
            capture_output=True,
            timeout=120,
        )
        nodes: list[str] = []

        def two_nodes() -> bool:
            nonlocal nodes
            done = _exec(head, "python", "-c", ALIVE_NODES, check=False)
            nodes = (
                json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 and done.stdout.strip() else []
            )
            return len(nodes) == 2

        _wait("a head and a worker node alive", two_nodes, timeout=180)
        _figures["cluster_up_s"] = round(time.monotonic() - start, 1)
        start = time.monotonic()
        job = _exec(
            head,
            "ray",
            "job",
            "submit",
            "--address",
            "http://127.0.0.1:8265",
            "--submission-id",
            f"smoke-{suffix}",
            "--working-dir",
            "/home/shaprl/shaprl-ray",
            "--",
            "python",
            "jobs/sweep.py",
            "--study",
            "smoke",
            "--out",
            out,
            timeout=1200,
        )
        _figures["cluster_smoke_s"] = round(time.monotonic() - start, 1)
        status = _exec(head, "python", "-c", JOB_STATUS, f"smoke-{suffix}").stdout.strip()
        assert status == "SUCCEEDED", job.stdout[-3000:] + status
        rows = read_results(runs / "cluster-smoke" / "results")
        plan = pd.read_parquet(runs / "cluster-smoke" / "plan.parquet")
        assert sorted(rows.trial_id) == sorted(plan.trial_id) and rows.trial_id.is_unique
        assert (rows.status == "ok").all(), rows.error.dropna().tolist()
        # Trials ran on both nodes: Tune's trial actors (ImplicitFunc), each writing its rows into
        # the shared folder from the node it ran on.
        actors = json.loads(
            _exec(
                head,
                "ray",
                "list",
                "actors",
                "--address",
                "http://127.0.0.1:8265",
                "--detail",
                "--format",
                "json",
                "--limit",
                "10000",
                "--filter",
                "class_name=ImplicitFunc",
            ).stdout
        )
        assert {a["node_id"] for a in actors} == set(nodes), (actors, nodes)
        assert {f.stat().st_uid for f in (runs / "cluster-smoke" / "results").iterdir()} == {owner}
        trains = json.loads(_exec(head, "python", "-c", TRAIN_TASK_NODES).stdout.strip().splitlines()[-1])
        assert set(trains) == set(nodes)
        _figures["cluster_train_tasks_by_node"] = sorted(trains.values())
    finally:
        subprocess.run([*podman, "rm", "-f", "-t", "10", head, worker], capture_output=True, timeout=120)
        subprocess.run([*podman, "network", "rm", "-f", network], capture_output=True, timeout=60)
