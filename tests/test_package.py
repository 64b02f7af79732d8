"""The package as a user gets it: ``python -m build`` (an sdist, and the wheel built from it) and that wheel installed.

The first test builds both with setuptools' own PEP 517 hooks (what ``python -m build
--no-isolation`` calls; seconds) and lists what the wheel must hold: every module and every file
the package reads at run time (presets, the example study, the cost model's rates, the report's
templates, the pybullet-gym MJCF assets) and the ``shaprl`` entry point. The wheel stage (CI's
``.ci/wheel`` sets ``SHAPRL_WHEEL_STAGE=1``; skipped elsewhere) installs the wheel into a fresh
venv outside the checkout and runs ``shaprl demo`` there.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest

import shaprl_ray

ROOT = Path(__file__).resolve().parents[1]
#: What the package reads at run time besides its modules, as the wheel must hold it.
RUNTIME_FILES = [
    "shaprl_ray/py.typed",
    "shaprl_ray/study/example.toml",
    "shaprl_ray/study/rates.json",
    *(f"shaprl_ray/study/presets/{name}.toml" for name in ("laptop", "paper", "paper-original", "small", "smoke")),
    "shaprl_ray/report/templates/report.html.j2",
    "shaprl_ray/report/templates/practice.html.j2",
    *(
        f"shaprl_ray/envs/pybullet_gym/assets/{name}"
        for name in ("hopper.xml", "walker2d.xml", "half_cheetah.xml", "inverted_pendulum.xml", "plane_stadium.sdf")
    ),
]


def build(out: Path) -> tuple[Path, Path]:
    """Build the sdist from the checkout and the wheel from the unpacked sdist, as ``python -m build`` does."""
    out.mkdir(parents=True, exist_ok=True)

    def hook(name: str, source: Path) -> Path:
        call = f"from setuptools import build_meta; print(build_meta.{name}({str(out)!r}))"
        done = subprocess.run([sys.executable, "-c", call], cwd=source, capture_output=True, text=True, check=True)
        return out / done.stdout.strip().splitlines()[-1]

    sdist = hook("build_sdist", ROOT)
    with tarfile.open(sdist) as archive:
        archive.extractall(out / "src", filter="data")
    wheel = hook("build_wheel", out / "src" / sdist.name.removesuffix(".tar.gz"))
    return sdist, wheel


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return build(tmp_path_factory.mktemp("dist"))


def test_the_wheel_holds_every_module_and_runtime_file(built: tuple[Path, Path]) -> None:
    sdist, wheel = built
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        entry_points = archive.read(f"shaprl_ray-{shaprl_ray.__version__}.dist-info/entry_points.txt").decode()
    modules = {str(p.relative_to(ROOT)) for p in (ROOT / "shaprl_ray").rglob("*.py")}
    assert sorted(modules - names) == [] and sorted(set(RUNTIME_FILES) - names) == []
    assert "shaprl = shaprl_ray.cli:main" in entry_points
    assert not [n for n in names if not n.startswith(("shaprl_ray/", "shaprl_ray-"))], (
        "the wheel holds more than its package"
    )
    # The sdist holds what a wheel is built from, and the README, whose text is the package's description.
    with tarfile.open(sdist) as archive:
        members = {n.split("/", 1)[1] for n in archive.getnames() if "/" in n}
    assert {"pyproject.toml", "README.md", "LICENSE", *RUNTIME_FILES} <= members


def install(wheel: Path, venv: Path, full: bool) -> Path:
    """``wheel`` installed into a new venv at ``venv``; its python.

    With ``full``, the wheel's dependencies come from the lock through pip (torch's CPU build first,
    from PyTorch's index; minutes). Without, from this venv's installed packages, which the new one
    then sees through a ``.pth`` line, written after the wheel is in so that pip finds no other
    shaprl-ray: a path line runs none of their own ``.pth`` files, so this checkout's editable
    ``shaprl_ray`` stays out, and the wheel's copy is the one imported.
    """
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--python", str(python), "install", "-q"]
    lock = ROOT / "requirements" / "lock.txt"
    if full:
        torch = next(line for line in lock.read_text().splitlines() if line.startswith("torch=="))
        index = "https://download.pytorch.org/whl/cpu"
        subprocess.run([*pip, "-c", str(lock), "--extra-index-url", index, f"{torch}+cpu"], check=True)
        subprocess.run([*pip, "-c", str(lock), str(wheel)], check=True)
    else:
        subprocess.run([*pip, "--no-deps", str(wheel)], check=True)
        paths = subprocess.run(
            [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        )
        (Path(paths.stdout.strip()) / "_shaprl_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("SHAPRL_WHEEL_STAGE") != "1", reason="CI's wheel stage (.ci/wheel)")
def test_the_installed_wheel_runs_the_demo_outside_the_checkout(built: tuple[Path, Path], tmp_path: Path) -> None:
    _, wheel = built
    venv = tmp_path / "venv"
    python = install(wheel, venv, full=os.environ.get("SHAPRL_WHEEL_FULL") == "1")
    user = tmp_path / "user"  # the user's own folder: no checkout, no project venv on the PATH
    user.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RAY_", "PYTHON", "VIRTUAL_ENV"))}
    env["PATH"] = f"{venv / 'bin'}:/usr/bin:/bin"
    where = subprocess.run(
        [python, "-c", "import shaprl_ray; print(shaprl_ray.__file__)"],
        cwd=user,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert Path(where.strip()).is_relative_to(venv), where  # the wheel's copy, not the checkout's
    check = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "check"], capture_output=True, text=True
    )
    assert not [line for line in check.stdout.splitlines() if line.lower().startswith("shaprl-ray")], check.stdout
    demo = subprocess.run(
        [venv / "bin" / "shaprl", "demo", "--out", "demo"],
        cwd=user,
        env=env,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert demo.returncode == 0, demo.stdout[-3000:] + demo.stderr[-3000:]
    report = user / "demo" / "analysis" / "report.html"
    assert report.is_file() and f"report: {report.resolve()}" in demo.stdout
