"""requirements/lock.txt and lock-dev.txt: inside pyproject.toml's ranges, closed, and installed.

The locks are pip-compile's resolution of pyproject.toml with its [jax] and [contrib] extras, the dev lock with
[dev] too (requirements/compile.sh). These tests fail when pyproject.toml moves and the locks do
not (run requirements/compile.sh), when a lock misses a package that another locked package needs,
and when the venv the tests run in (CI's, made by the Makefile) is not exactly the dev lock.
"""

from __future__ import annotations

import re
import sysconfig
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

REPO = Path(__file__).resolve().parents[1]
LOCK = REPO / "requirements" / "lock.txt"
LOCK_DEV = REPO / "requirements" / "lock-dev.txt"
PROJECT = "shaprl-ray"


def lock_pins(path: Path) -> dict[str, str]:
    """{canonical name: version} of a lock file's ``name==version`` lines."""
    pins: dict[str, str] = {}
    for line in path.read_text().splitlines():
        match = re.match(r"([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)", line)
        if match:
            pins[canonicalize_name(match.group(1))] = match.group(2)
    return pins


#: Each lock and the extras it resolves.
LOCKS_AND_EXTRAS = [(LOCK, ("jax", "contrib")), (LOCK_DEV, ("jax", "contrib", "dev"))]


def direct_requirements(extras: tuple[str, ...]) -> list[Requirement]:
    """pyproject.toml's dependencies plus those of EXTRAS, and the locked tools (requirements/pip.in)."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    lines = list(project["dependencies"]) + [r for extra in extras for r in project["optional-dependencies"][extra]]
    lines += [line.split("#")[0].strip() for line in (REPO / "requirements" / "pip.in").read_text().splitlines()]
    return [Requirement(line) for line in lines if line]


def applies(requirement: Requirement, extras: set[str]) -> bool:
    """Whether REQUIREMENT holds here (this Python, this platform) for a dist asked with EXTRAS."""
    if requirement.marker is None:
        return True
    return any(requirement.marker.evaluate({"extra": extra}) for extra in (extras or {""}))


def release(version: str) -> str:
    """VERSION without its local label: torch's build (2.13.0+cpu -> 2.13.0)."""
    return version.split("+", 1)[0]


@pytest.mark.parametrize(
    "lock, extras", [(LOCK, ("jax", "contrib")), (LOCK_DEV, ("jax", "contrib", "dev"))], ids=["runtime", "dev"]
)
def test_lock_pins_every_direct_requirement_inside_its_range(lock: Path, extras: tuple[str, ...]) -> None:
    pins = lock_pins(lock)
    for requirement in direct_requirements(extras):
        if not applies(requirement, set()):
            continue
        name = canonicalize_name(requirement.name)
        assert name in pins, f"{lock.name} has no {requirement}: run requirements/compile.sh"
        assert requirement.specifier.contains(pins[name], prereleases=True), (
            f"{lock.name}: {name}=={pins[name]} is outside pyproject.toml's {requirement}: run requirements/compile.sh"
        )


def test_lock_keeps_the_constraints_with_torch_at_its_release_only() -> None:
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        constraint = Requirement(line)
        (pinned,) = [spec.version for spec in constraint.specifier if spec.operator == "=="]
        for lock in (LOCK, LOCK_DEV):
            # The locks carry the release; the installers choose torch's build (CPU by default).
            assert lock_pins(lock)[canonicalize_name(constraint.name)] == release(pinned), lock.name
    assert lock_pins(LOCK)["torch"] == lock_pins(LOCK_DEV)["torch"] == "2.13.0"


def test_dev_lock_is_the_runtime_lock_plus_the_dev_tools() -> None:
    runtime, dev = lock_pins(LOCK), lock_pins(LOCK_DEV)
    assert {name: dev.get(name) for name in runtime} == runtime  # same versions where they share
    assert {"pytest", "playwright"} <= set(dev) - set(runtime)
    assert not {"pytest", "playwright", "pytest-timeout"} & set(runtime)
    assert {"sbx-rl", "jax", "jaxlib"} <= set(runtime)  # the image can train backend = "sbx" studies


def _installed() -> dict[str, metadata.Distribution]:
    """The distributions installed in this environment's site-packages (not whatever else is on
    sys.path: an imported ray puts its vendored psutil and colorama there)."""
    folders = sorted({sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]})
    dists: dict[str, metadata.Distribution] = {}
    for dist in metadata.distributions(path=folders):
        dists.setdefault(canonicalize_name(dist.metadata["Name"]), dist)
    return dists


@pytest.mark.parametrize(
    "lock, extras", [(LOCK, ("jax", "contrib")), (LOCK_DEV, ("jax", "contrib", "dev"))], ids=["runtime", "dev"]
)
def test_lock_is_closed_under_what_its_packages_require(lock: Path, extras: tuple[str, ...]) -> None:
    # Walk the requirements from pyproject.toml down through the installed packages' own metadata
    # (this venv is the dev lock, checked below): every package reached is locked, in range, and
    # nothing locked is unreachable.
    pins, installed = lock_pins(lock), _installed()
    reached: dict[str, set[str]] = {}
    todo = [(r, "pyproject.toml") for r in direct_requirements(extras) if applies(r, set())]
    while todo:
        requirement, needed_by = todo.pop()
        name = canonicalize_name(requirement.name)
        assert name in pins, (
            f"{lock.name} lacks {name}, which {needed_by} needs ({requirement}): run requirements/compile.sh"
        )
        assert requirement.specifier.contains(pins[name], prereleases=True), (
            f"{lock.name}: {name}=={pins[name]} vs {requirement}"
        )
        asked = set(requirement.extras)
        if name in reached and asked <= reached[name]:
            continue
        reached[name] = reached.get(name, set()) | asked
        dist = installed[name]
        todo += [(Requirement(r), name) for r in dist.requires or [] if applies(Requirement(r), asked)]
    assert set(reached) == set(pins), f"locked but needed by nothing: {sorted(set(pins) - set(reached))}"


def test_this_venv_is_exactly_the_dev_lock_with_the_cpu_torch() -> None:
    installed = {name: dist.version for name, dist in _installed().items() if name != PROJECT}
    expected = {**lock_pins(LOCK_DEV), "torch": lock_pins(LOCK_DEV)["torch"] + "+cpu"}
    if Version(installed.get("torch", "0")).local not in (None, "cpu"):
        pytest.skip(f"this venv has torch {installed['torch']} (make TORCH=...), off the lock's CPU build")
    assert installed == expected, "this venv is not the lock's: rm -r .venv && make .venv/.installed"
