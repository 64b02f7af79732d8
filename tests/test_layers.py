"""The package's layers: data flows one way, and each layer imports only what comes before it.

The layers and what each may import (besides itself) are the ones ``shaprl_ray/__init__.py``
documents; a module importing against the flow fails here, as does the analysis pulling in the
training side's heavy libraries, or the reverse.
"""

from __future__ import annotations

import ast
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
    "closed_loop": BASE | {"envs", "study", "store", "training", "analysis"},
    "demo": BASE | {"envs", "study", "store", "training", "analysis"},
    "watch": BASE | {"envs", "study", "store", "training"},
    "cli": BASE | {"envs", "study", "store", "training", "analysis", "closed_loop", "demo", "watch"},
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


def test_the_training_side_does_not_load_the_analysis_libraries() -> None:
    loaded = _loaded("shaprl_ray.training.sweep")
    assert {"torch", "ray"} <= loaded
    assert not loaded & {"catboost", "shap", "sklearn", "matplotlib", "seaborn"}, loaded


def test_the_command_line_starts_without_heavy_libraries() -> None:
    # `shaprl --help` and a bad argument answer at once: nothing heavy is imported to build the parser.
    assert not _loaded("shaprl_ray.cli") & {"torch", "catboost", "ray", "stable_baselines3", "shap", "pybullet"}
