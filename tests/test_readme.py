"""The README is a contract: its schema table, its study example and its commands must be true."""

from __future__ import annotations

import re
import runpy
import tomllib
from pathlib import Path

import pytest

from shaprl_ray.cli import COMMANDS
from shaprl_ray.store.schema import schema_markdown
from shaprl_ray.study.study import PRESETS, SensitivityOptions, parse_study

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_schema_table_is_the_code_schema() -> None:
    assert schema_markdown() in README


def test_study_example_is_a_valid_study() -> None:
    section = README.split("## Studies and presets", 1)[1]
    example = re.search(r"```toml\n(.*?)```", section, re.S)
    assert example is not None, "the README's study section shows no TOML example"
    study = parse_study(tomllib.loads(example.group(1)))
    assert study.name == "my-study" and study.algorithms == ("PPO", "SAC") and study.sb3["DDPG"]["batch_size"] == 256
    assert study.sensitivity == SensitivityOptions(enabled=False, delta=0.05, episodes=5)


def test_every_preset_and_subcommand_is_documented() -> None:
    for preset in PRESETS:
        assert f"| `{preset}` |" in README, preset
    for name in COMMANDS:
        assert f"shaprl {name}" in README, name


def test_generated_regions_are_fresh() -> None:
    # README and docs tables of figures are generated from their results files; a stale one fails.
    generate = runpy.run_path(str(ROOT / "docs" / "generate.py"))
    for path in generate["DOCUMENTS"]:
        text = path.read_text()
        assert "<!-- generated:" not in text or generate["render"](text)[1] == [], (
            f"{path.name} is stale: run `python docs/generate.py`"
        )


def test_an_unknown_generated_region_is_an_error() -> None:
    generate = runpy.run_path(str(ROOT / "docs" / "generate.py"))
    with pytest.raises(SystemExit, match="unknown generated region 'nonsense'"):
        generate["render"]("<!-- generated: nonsense -->\nold\n<!-- end: nonsense -->\n")
