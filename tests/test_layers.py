"""The package's layers: data flows one way, and each layer imports only what comes before it.

The layers and what each may import (besides itself) are the ones ``shaprl_ray/__init__.py``
documents; a module importing against the flow fails here, as does the analysis pulling in the
training side's heavy libraries, or the reverse, and any import cycle between two modules.
"""

from __future__ import annotations

import ast
import graphlib
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "shaprl_ray"
BASE = {"vocab", "errors", "common", "tasks"}
# layer -> the layers its modules may import
ALLOWED = {
    "vocab": {"errors", "tasks"},
    "errors": set(),
    "tasks": {"errors"},
    "common": set(),
    "envs": BASE,
    "study": BASE,
    "store": BASE,
    "training": BASE | {"envs", "study", "store"},
    "analysis": BASE | {"store"},
    "report": BASE | {"analysis"},
    "validation": BASE | {"envs", "study", "store", "training", "analysis"},
    "demo": BASE | {"envs", "study", "store", "training", "analysis", "report"},
    "watch": BASE | {"envs", "study", "store", "training"},
    "api": BASE | {"store", "analysis", "report"},
    "cli": BASE | {"envs", "study", "store", "training", "analysis", "report", "validation", "demo", "watch"},
    "__main__": {"cli"},
    "__init__": set(),
}


def _layer(path: Path) -> str:
    return path.relative_to(PACKAGE).parts[0].removesuffix(".py")


def _imports(path: Path) -> set[str]:
    """The first component under shaprl_ray of every module ``path`` imports (lazy imports included)."""
    layers = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "shaprl_ray" and len(parts) > 1 and parts[1] in ALLOWED:
                layers.add(parts[1])
    return layers


def _module(path: Path) -> str:
    """The dotted name of the module at ``path`` (a package's ``__init__.py``: the package)."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module(path): path for path in PACKAGE.rglob("*.py")}


def _packages(module: str) -> set[str]:
    """The packages above ``module``, which Python runs before it."""
    parts = module.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


def _imported_modules(path: Path) -> set[str]:
    """The package's modules that ``path`` imports anywhere in its code (lazy imports included).

    An import runs the module it names and the packages above it, except the packages that hold
    ``path`` itself: those are running already (importing a submodule from them is no cycle).
    """
    me = _module(path)
    named = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            named |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0 and node.module, f"{path}: a relative import"
            # `from P import x` imports the submodule P.x where there is one, else the name x from P
            named |= {
                f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in MODULES else node.module for a in node.names
            }
    found = set()
    for name in named:
        if name.split(".")[0] == PACKAGE.name:
            found |= {name} | (_packages(name) - _packages(me) - {me})
    return found & set(MODULES) - {me}


def test_no_module_imports_itself_through_others() -> None:
    graph = {module: _imported_modules(path) for module, path in MODULES.items()}
    # The graph holds lazy imports: the command line imports the pipeline only inside cmd_analyze.
    assert "shaprl_ray.analysis.pipeline" in graph["shaprl_ray.cli"]
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as exc:
        pytest.fail(f"import cycle: {' -> '.join(exc.args[1])}")


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_every_module_imports_only_the_layers_before_it(path: Path) -> None:
    layer = _layer(path)
    assert layer in ALLOWED, f"{path} is in no documented layer"
    against = _imports(path) - ALLOWED[layer] - {layer}
    assert not against, f"{path.relative_to(PACKAGE)} ({layer}) imports {sorted(against)} against the flow"


def _loaded(module: str) -> set[str]:
    code = f"import sys, {module}; print(' '.join(sorted({{m.split('.')[0] for m in sys.modules}})))"
    return set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split())


def test_the_analysis_does_not_load_the_training_side() -> None:
    loaded = _loaded("shaprl_ray.analysis.pipeline")
    assert {"catboost", "sklearn"} <= loaded  # the check itself works
    assert not loaded & {"torch", "stable_baselines3", "pybullet", "mujoco", "ray"}, loaded


def test_the_report_loads_no_fitting_library_and_no_training_side() -> None:
    # It presents an analysis folder: re-rendering one needs neither CatBoost nor scikit-learn.
    loaded = _loaded("shaprl_ray.report.page")
    assert {"jinja2", "matplotlib"} <= loaded  # the check itself works
    assert not loaded & {"catboost", "sklearn", "torch", "stable_baselines3", "pybullet", "mujoco", "ray"}, loaded


def test_the_training_side_does_not_load_the_analysis_libraries() -> None:
    loaded = _loaded("shaprl_ray.training.sweep")
    assert {"torch", "ray"} <= loaded
    assert not loaded & {"catboost", "shap", "sklearn", "matplotlib", "seaborn"}, loaded


def test_the_command_line_starts_without_heavy_libraries() -> None:
    # `shaprl --help` and a bad argument answer at once: nothing heavy is imported to build the parser.
    assert not _loaded("shaprl_ray.cli") & {"torch", "catboost", "ray", "stable_baselines3", "shap", "pybullet"}


#: Past this many lines a module says in its docstring why its one concept needs them.
MODULE_LINES = 500


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_a_long_module_says_why_it_is_long(path: Path) -> None:
    text = path.read_text()
    if text.count("\n") <= MODULE_LINES:
        return
    doc = ast.get_docstring(ast.parse(text)) or ""
    assert "The module's length is" in doc, f"{path.name}: {text.count(chr(10))} lines and no reason in its docstring"
