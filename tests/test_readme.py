"""The README and its pages are a contract: the schema, the study example, the presets, the commands and the
install they state must be the code's."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from shaprl_ray.cli import COMMANDS
from shaprl_ray.store.schema import schema_markdown
from shaprl_ray.study.study import PRESETS, SensitivityOptions, parse_study

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DOCS = {path.name: path.read_text() for path in (ROOT / "docs").glob("*.md")}


def test_schema_table_is_the_code_schema() -> None:
    assert schema_markdown() in DOCS["dataset.md"]


def test_study_example_is_a_valid_study() -> None:
    example = re.search(r"```toml\n(.*?)```", DOCS["studies.md"], re.S)
    assert example is not None, "docs/studies.md shows no TOML example"
    study = parse_study(tomllib.loads(example.group(1)))
    assert study.name == "my-study" and study.algorithms == ("PPO", "SAC") and study.sb3["DDPG"]["batch_size"] == 256
    assert study.sensitivity == SensitivityOptions(enabled=False, delta=0.05, episodes=5)


def test_every_preset_and_subcommand_is_documented() -> None:
    for preset in PRESETS:
        assert f"| `{preset}` |" in DOCS["studies.md"], preset
    # Beyond the generated reference: every command is used somewhere in the prose or examples.
    cli = re.sub(r"<!-- generated: cli -->.*?<!-- end: cli -->", "", DOCS["cli.md"], flags=re.S)
    text = README + cli + "".join(t for name, t in DOCS.items() if name != "cli.md")
    for name in COMMANDS:
        assert f"shaprl {name}" in text, name


def test_the_supported_platform_is_the_one_make_checks() -> None:
    # One platform, stated once in the README and enforced by the Makefile before it builds anything.
    assert "Linux x86_64 with Python 3.11" in README
    makefile = (ROOT / "Makefile").read_text()
    check = re.search(r"^PLATFORM_CHECK = (.*?)\n\n", makefile, re.S | re.M)
    assert check is not None and "'Linux x86_64'" in check.group(1) and "(3, 11)" in check.group(1)
    assert '-c "$(PLATFORM_CHECK)"' in makefile.split("$(STAMP):", 1)[1].split("\n\n", 1)[0]


def test_the_torch_build_the_readme_promises_is_the_makefiles() -> None:
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^TORCH \?= cpu$", makefile, re.M)
    assert "https://download.pytorch.org/whl/$(TORCH)" in makefile
    assert "https://download.pytorch.org/whl/cpu" in README and "TORCH=cu126" in README
