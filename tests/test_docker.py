"""docker/Dockerfile and .dockerignore: what can be checked without building, then a real build.

The build runs only where a Docker engine answers (``docker info``); everything else reads the
files: the install matches the Makefile's, the user is not root, every copied file reaches the
build context, and the default command is one the CLI accepts.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import tomllib
from pathlib import Path
from typing import NamedTuple

import pytest

from shaprl_ray.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
DOCKERFILE = REPO / "docker" / "Dockerfile"
DOCKERIGNORE = REPO / ".dockerignore"


class PipInstall(NamedTuple):
    """The parts of one ``pip install`` command line that decide what gets installed."""

    constraints: tuple[str, ...]
    editables: tuple[str, ...]
    requirements: tuple[str, ...]


def pip_install_spec(command: str) -> PipInstall:
    """Parse one shell command ``... pip install [options] [-e target] [requirements]``."""
    words = shlex.split(command)
    words = words[words.index("install", words.index("pip")) + 1 :]
    constraints, editables, requirements = [], [], []
    takes_value = {"-c": constraints, "--constraint": constraints, "-e": editables, "--editable": editables}
    valued_options = {"-i", "--index-url", "--extra-index-url", "-f", "--find-links", "-r", "--requirement"}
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


def makefile_install() -> PipInstall:
    """The project install of the Makefile's venv rule (the line ``make test`` and CI run)."""
    lines = [
        line
        for line in (REPO / "Makefile").read_text().splitlines()
        if "pip install" in line and (" -e " in line or "--editable" in line)
    ]
    assert len(lines) == 1, lines
    return pip_install_spec(lines[0])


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


def run_commands() -> list[tuple[int, str]]:
    """(instruction index, one shell command) of every RUN, split at ``&&``, ``||`` and ``;``."""
    return [
        (i, part.strip())
        for i, (op, args) in enumerate(dockerfile_instructions())
        if op == "RUN"
        for part in re.split(r"&&|\|\||;", args)
        if part.strip()
    ]


def copies() -> list[tuple[int, list[str], str]]:
    """(instruction index, sources, destination) of every COPY/ADD from the build context."""
    out = []
    for i, (op, args) in enumerate(dockerfile_instructions()):
        if op in ("COPY", "ADD"):
            words = json.loads(args) if args.startswith("[") else shlex.split(args)
            if any(w.startswith("--from") for w in words):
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


def test_project_install_is_the_makefiles() -> None:
    make = makefile_install()
    assert make.constraints == ("constraints.txt",) and make.editables == (".[dev]",)
    installs = [pip_install_spec(cmd) for _, cmd in run_commands() if "pip install" in cmd]
    project = [p for p in installs if p.editables]
    assert project == [make]
    # Every pip install honours the same pins (torch == the tested CPU build included).
    upgrades_only = [p for p in installs if p.requirements == ("pip",)]
    assert all(p.constraints == make.constraints for p in installs if p not in upgrades_only)


def test_what_the_install_needs_is_copied_before_it() -> None:
    install_at = next(i for i, cmd in run_commands() if "pip install" in cmd and pip_install_spec(cmd).editables)
    first_constrained = next(
        i for i, cmd in run_commands() if "pip install" in cmd and pip_install_spec(cmd).constraints
    )

    def copied_before(at):
        return {Path(s).as_posix() for i, sources, _ in copies() if i < at for s in sources}

    readme = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["readme"]
    assert "constraints.txt" in copied_before(first_constrained)
    assert {"constraints.txt", "pyproject.toml", readme, "shaprl_ray"} <= copied_before(install_at)


def test_user_is_not_root_from_before_entrypoint_and_cmd() -> None:
    instructions = dockerfile_instructions()
    ops = [op for op, _ in instructions]
    users = [(i, args) for i, (op, args) in enumerate(instructions) if op == "USER"]
    assert users, "no USER: the container would run as root"
    last_at, user = users[-1]
    assert user.split(":")[0] not in ("root", "0")
    assert last_at < ops.index("ENTRYPOINT") and last_at < ops.index("CMD")
    created = [cmd for i, cmd in run_commands() if i < users[0][0] and cmd.startswith("useradd")]
    assert created and shlex.split(created[0])[-1] == user
    env = " ".join(args for op, args in instructions if op == "ENV")
    assert re.search(rf"HOME=/home/{user}\b", env)  # Ray's launcher reads HOME from the image


def test_launcher_tools_are_installed() -> None:
    # Ray's cluster launcher rsyncs its bootstrap files into the container and the head's
    # autoscaler ssh-es to the workers from inside it.
    apt = " ".join(cmd for _, cmd in run_commands() if "apt-get install" in cmd).split()
    assert {"rsync", "openssh-client"} <= set(apt)


def test_copied_files_exist_and_reach_the_build_context() -> None:
    files = repo_files()
    sources = [s for _, srcs, _ in copies() for s in srcs]
    assert sources
    for source in sources:
        assert (REPO / source).exists(), source
        assert not dockerignored(source), source
        under = [f for f in files if f == source or f.startswith(source.rstrip("/") + "/")]
        assert under, f"{source}: no files"
        assert not [f for f in under if dockerignored(f)], source


def test_dockerignore_keeps_local_state_out() -> None:
    for path in (
        ".venv/bin/python",
        ".git/HEAD",
        "runs/demo/summary.json",
        "shaprl_ray/__pycache__/cli.cpython-311.pyc",
        "shaprl_ray.egg-info/PKG-INFO",
    ):
        assert dockerignored(path), path
    for path in ("shaprl_ray/cli.py", "shaprl_ray/presets/smoke.toml", "pyproject.toml", "jobs/sweep.py"):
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


def _docker_engine() -> str | None:
    """Why no image can be built here, or None if a Docker engine answers."""
    if shutil.which("docker") is None:
        return "no docker binary"
    info = subprocess.run(["docker", "info"], capture_output=True, text=True, timeout=60)
    if info.returncode != 0:
        return "no Docker engine: `docker info` failed: " + (info.stderr.strip().splitlines() or ["?"])[-1]
    return None


@pytest.mark.slow
def test_image_builds_and_runs_as_its_user() -> None:
    reason = _docker_engine()
    if reason:
        pytest.skip(reason)
    tag = "shaprl-ray:test"
    subprocess.run(["docker", "build", "-f", str(DOCKERFILE), "-t", tag, str(REPO)], check=True, timeout=3600)

    def run(*argv):
        return subprocess.run(["docker", "run", "--rm", *argv], capture_output=True, text=True, timeout=300)

    uid = run("--entrypoint", "id", tag, "-u")
    assert uid.returncode == 0 and uid.stdout.strip() != "0"
    assert run(tag, "--help").returncode == 0  # ENTRYPOINT shaprl
    assert run("--entrypoint", "ray", tag, "--version").returncode == 0  # for cluster.yaml
    # What cluster.yaml's launcher does: clear the entrypoint and run bash.
    assert run("--entrypoint=", tag, "bash", "-c", "python -c 'import shaprl_ray.envs'").returncode == 0
