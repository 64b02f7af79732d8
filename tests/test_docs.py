"""The docs cannot go stale: every command they show is run or checked, every link resolves, every fence closes.

Commands in ``bash`` blocks are checked by what they call: ``shaprl`` (and ``jobs/*.py``) through
the real argument parser, with the study each names loaded; ``--help`` ones are run; ``make`` targets
must exist in the Makefile; scripts must exist; the cluster tools (``ray``, ``aws``, ``kubectl``, ...)
may run only on a cloud, so only the repository files they name are checked. TOML blocks must be
valid studies. Regions between ``<!-- generated: NAME -->`` markers must equal what
``docs/generate.py`` writes.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import runpy
import shlex
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

from shaprl_ray.cli import build_parser
from shaprl_ray.study.study import PRESETS, load_study, parse_study

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "analysis" / "README.md"]
#: Tools the docs run that need a cloud, a cluster or a registry: only the repository files they name are checked.
EXTERNAL = {"ray", "aws", "kubectl", "docker", "git", "mkdir", "tail", "scp"}
FENCE = re.compile(r"^ {0,3}(```+)(.*)$")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
REGION = re.compile(r"<!-- generated: [\w-]+ -->\n.*?<!-- end: [\w-]+ -->", re.S)


def fence_errors(text: str) -> list[str]:
    """Where ``text``'s code fences are wrong: an opening fence must name its language, a closing one nothing."""
    errors, open_at = [], None
    for number, line in enumerate(text.splitlines(), 1):
        match = FENCE.match(line)
        if not match:
            continue
        info = match[2].strip()
        if open_at is None and not info:
            errors.append(f"line {number}: a fence opens with no language (a stray closing fence?)")
        elif open_at is None:
            open_at = number
        elif info:
            errors.append(f"line {number}: a fence with a language inside the block opened at line {open_at}")
        else:
            open_at = None
    if open_at is not None:
        errors.append(f"line {open_at}: the code block opened here never closes")
    return errors


def code_blocks(text: str, language: str) -> Iterator[str]:
    """The bodies of ``text``'s fenced blocks in ``language``."""
    yield from re.findall(rf"^```{language}\n(.*?)^```$", text, re.S | re.M)


def without_blocks(text: str) -> str:
    """``text`` without its fenced code blocks."""
    return re.sub(r"^```.*?^```$", "", text, flags=re.S | re.M)


def prose(text: str) -> str:
    """``text`` without its code blocks and inline code (links inside them are examples, not links)."""
    return re.sub(r"`[^`\n]*`", "", without_blocks(text))


def slug(heading: str) -> str:
    """GitHub's anchor for a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    return {slug(m) for m in re.findall(r"^#+ (.*)$", without_blocks(path.read_text()), re.M)}


def link_errors(path: Path, text: str) -> list[str]:
    """Relative links and images of ``text`` (the document at ``path``) whose file or heading does not exist."""
    errors = []
    for target in LINK.findall(prose(text)):
        if re.match(r"[a-z]+:", target):
            continue  # http(s), mailto: the web is not checked here
        file_part, _, anchor = target.partition("#")
        resolved = (path.parent / file_part).resolve() if file_part else path
        if not resolved.exists():
            errors.append(f"{target}: no such file")
            continue
        if anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            errors.append(f"{target}: no heading #{anchor} in {resolved.name}")
    return errors


def commands(block: str) -> Iterator[list[str]]:
    """The commands of a bash block: continuations joined, comments dropped, ``&&`` and ``;`` split."""
    text = block.replace("\\\n", " ")
    for line in text.splitlines():
        words = shlex.split(line, comments=True)
        current: list[str] = []
        for word in [*words, ";"]:
            if word in ("&&", ";", "&", "|"):
                if current:
                    yield current
                current = []
            else:
                current.append(word)


def _strip_wrappers(words: list[str]) -> list[str]:
    """``words`` without redirections, environment assignments, ``nice -n N`` and ``nohup``."""
    kept: list[str] = []
    for word in words:
        if kept and kept[-1] in (">", ">>"):
            kept.pop()  # the redirection and its file
        elif not re.fullmatch(r"\d?>&\d", word):
            kept.append(word)
    words = kept
    while words and (re.match(r"^[A-Z_]+=", words[0]) or words[0] in ("nohup", "nice")):
        words = words[3:] if words[0] == "nice" and words[1:2] == ["-n"] else words[1:]
    return words


def _parse_shaprl(args: list[str]) -> None:
    """Parse ``args`` with ``shaprl``'s own parser (``--help`` runs); load the study a sweep names."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            parsed = build_parser().parse_args(args)
        except SystemExit as exc:
            assert exc.code == 0, f"shaprl {' '.join(args)}: the parser refuses it"
            assert out.getvalue().startswith("usage: shaprl"), args
            return
    study = getattr(parsed, "study", None)
    if study is not None and parsed.command == "sweep":
        assert study in PRESETS or (ROOT / study).is_file(), f"--study {study}: no such preset or file"
        load_study(study if study in PRESETS else ROOT / study)


def _repo_files_exist(words: list[str]) -> None:
    """Every word that names a file of the repository (a path under one of its folders, or a file
    of a kind it keeps: ``.yaml``, ``.toml``, ``.py``) exists."""
    top = {p.name for p in ROOT.iterdir()} - {".venv", "runs"}
    for word in words:
        if "://" in word or word.startswith(("/", "-", "$")) or re.search(r"[A-Z]{4,}", word):
            continue  # URIs, absolute paths, options, variables and PLACEHOLDERS
        if word.split("/", 1)[0] in top or re.search(r"\.(ya?ml|toml|py)$", word):
            assert (ROOT / word).exists(), f"{word}: named in the docs but not in the repository"


def check_command(words: list[str]) -> None:
    """Fail unless ``words``, one command the docs show, is what the repository provides."""
    words = _strip_wrappers(words)
    tool, args = words[0], words[1:]
    if tool in ("shaprl", ".venv/bin/shaprl"):
        _parse_shaprl(args)
    elif tool in ("python", ".venv/bin/python") and args[:2] == ["-m", "shaprl_ray"]:
        _parse_shaprl(args[2:])
    elif tool in ("python", ".venv/bin/python"):
        script = args[0]
        assert (ROOT / script).is_file(), f"{script}: no such script"
        job = re.fullmatch(r"jobs/(sweep|validate)\.py", script)
        if job:  # the jobs are `shaprl <command>` attached to a cluster
            _parse_shaprl([job[1], *args[1:]])
    elif tool == "make":
        makefile = (ROOT / "Makefile").read_text()
        for target in (a for a in args if "=" not in a):
            assert target == ".venv/.installed" or re.search(rf"^{re.escape(target)}:", makefile, re.M), target
    elif tool == "source":
        assert len(args) == 1 and args[0].endswith("/bin/activate"), args
    elif tool in (".venv/bin/pip", "pip"):
        assert args[0] in ("install", "wheel"), args
        _repo_files_exist([a for a in args if not a.startswith("dist/")])  # dist/: what `pip wheel` wrote
    elif re.fullmatch(r"python3(\.\d+)?", tool):
        assert args[:2] == ["-m", "venv"], args
    elif tool in EXTERNAL:
        if "--" in args:  # ray job submit ... -- <the job's command>
            check_command(args[args.index("--") + 1 :])
            args = args[: args.index("--")]
        _repo_files_exist(args)
    else:
        raise AssertionError(f"{' '.join(words)}: {tool} is no command these docs know how to check")


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda p: p.name)
def test_fences_are_balanced(path: Path) -> None:
    assert fence_errors(path.read_text()) == []


def test_a_stray_fence_fails() -> None:
    # A bare opening fence turns the heading and the table after it into code.
    stray = "text\n```\n## The twin tasks\n| a |\n```python\nimport x\n```\n"
    assert fence_errors(stray)[0].startswith("line 2: a fence opens with no language")
    assert fence_errors("```bash\nmake\n")[0] == "line 1: the code block opened here never closes"
    assert fence_errors("```bash\nmake\n```\n") == []


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda p: p.name)
def test_links_and_images_exist(path: Path) -> None:
    assert link_errors(path, path.read_text()) == []


def test_a_broken_link_fails() -> None:
    page = ROOT / "docs" / "faq.md"
    text = "[a](nowhere.md) [b](cluster.md#no-such-heading) [c](cluster.md#the-image) `[d](code.md)` [e](https://x.org)"
    assert link_errors(page, text) == [
        "nowhere.md: no such file",
        "cluster.md#no-such-heading: no heading #no-such-heading in cluster.md",
    ]


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda p: p.name)
def test_every_shell_command_is_checked(path: Path) -> None:
    shown = [c for block in code_blocks(path.read_text(), "bash") for c in commands(block)]
    for words in shown:
        check_command(words)


def test_a_wrong_command_fails() -> None:
    for wrong in (
        "shaprl sweep --study no-such-preset --out runs/x",
        "shaprl analyse runs/x --out y",
        "make nonsense",
        "python analysis/no_such_script.py",
        "ray up no-such-cluster.yaml",
        "ray job submit --address http://127.0.0.1:8265 -- python jobs/sweep.py --study paper",
        "frobnicate --now",
    ):
        with pytest.raises(AssertionError):
            check_command(next(commands(wrong)))


def test_help_runs_from_the_entry_point() -> None:
    # The docs' first command after `make`: the installed entry point, not the parser alone.
    shaprl = Path(sys.executable).with_name("shaprl")
    out = subprocess.run([str(shaprl), "--help"], capture_output=True, text=True, check=True, timeout=120).stdout
    assert out.startswith("usage: shaprl") and "sweep" in out and "watch" in out


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda p: p.name)
def test_every_toml_block_is_a_valid_study(path: Path) -> None:
    for block in code_blocks(path.read_text(), "toml"):
        parse_study(tomllib.loads(block))


def test_generated_regions_are_fresh() -> None:
    generate = runpy.run_path(str(ROOT / "docs" / "generate.py"))
    used: set[str] = set()
    for path in generate["DOCUMENTS"]:
        text = path.read_text()
        used |= set(re.findall(r"<!-- generated: ([\w-]+) -->", text))
        assert generate["render"](text)[1] == [], f"{path.name} is stale: run `python docs/generate.py`"
    assert used == set(generate["REGIONS"]), "a region nobody shows, or one shown twice under another name"


def test_an_unknown_generated_region_is_an_error() -> None:
    generate = runpy.run_path(str(ROOT / "docs" / "generate.py"))
    with pytest.raises(SystemExit, match="unknown generated region 'nonsense'"):
        generate["render"]("<!-- generated: nonsense -->\nold\n<!-- end: nonsense -->\n")


def test_the_analysis_folder_says_what_each_script_writes() -> None:
    # Each script of the root analysis/ folder, and each result it keeps in analysis/results/, is in its README.
    folder = ROOT / "analysis"
    readme = (folder / "README.md").read_text()
    named = [f"`{p.name}`" for p in sorted(folder.glob("*.py"))] + [p.name for p in (folder / "results").iterdir()]
    assert [n for n in named if n not in readme] == []
    assert not [p.name for p in folder.iterdir() if p.suffix in (".md", ".json") and p.name != "README.md"]


def test_every_page_is_reachable_from_the_readme() -> None:
    readme = (ROOT / "README.md").read_text()
    for page in (ROOT / "docs").glob("*.md"):
        assert f"(docs/{page.name}" in readme, f"docs/{page.name} is not linked from the README"


def test_no_measured_figure_is_typed_by_hand() -> None:
    generate = runpy.run_path(str(ROOT / "docs" / "generate.py"))
    for path in generate["FIGURE_PAGES"]:
        assert generate["typed_figures"](path.read_text()) == [], f"{path.name}: a figure typed by hand"


def test_a_planted_stale_figure_fails() -> None:
    # The three ways a figure goes stale: typed in prose, an inline value left behind by a new
    # measurement, a code constant quoted after the code changed.
    generate = runpy.run_path(str(ROOT / "docs" / "generate.py"))
    typed = "The analysis takes 45.9 s (162x a fit), ~610 MiB; the target is >= 1.8x, 2 x 3 episodes."
    assert generate["typed_figures"](typed) == ["line 1: 45.9 s", "line 1: 162x", "line 1: ~610 MiB"]
    measured = generate["value"]("analysis:figures.analysis_s", ".0f")
    stale_result = f"took <!-- value: analysis:figures.analysis_s .0f -->{float(measured) + 1:.0f}<!-- /value --> s"
    assert generate["render"](stale_result)[1] == ["value analysis:figures.analysis_s"]
    stale_code = "runs of <!-- value: code:shaprl_ray.training.sweep.TRIALS_PER_RUN , -->1,000<!-- /value --> trials"
    fresh, changed = generate["render"](stale_code)
    assert changed == ["value code:shaprl_ray.training.sweep.TRIALS_PER_RUN"]
    from shaprl_ray.training.sweep import TRIALS_PER_RUN

    assert f"-->{TRIALS_PER_RUN:,}<!--" in fresh and generate["render"](fresh)[1] == []
    assert generate["typed_figures"](stale_result) == []  # a value is not typed, whatever it holds


def test_every_option_shows_its_default() -> None:
    from shaprl_ray.cli import _HelpFormatter

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    hidden = []
    for name, command in sub.choices.items():
        formatter = _HelpFormatter(name)
        valued = [a for a in command._actions if a.option_strings and a.nargs != 0]
        for action in valued:
            shown = "default" in (formatter._get_help_string(action) or "")
            if action.default not in (None, argparse.SUPPRESS) and not shown:
                hidden.append(f"{name} {action.option_strings[0]}")
    assert hidden == []
    assert sub.choices["twins"].get_default("out") == "runs/twins"  # a new folder, never the repository's results


@pytest.mark.slow
def test_the_python_api_page_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Its blocks in order, in one namespace, from a folder holding a dataset at runs/demo, as the page says.
    from synthetic_results import write_synthetic

    write_synthetic(tmp_path / "runs" / "demo", algorithms=("PPO", "SAC"), configs=6)
    monkeypatch.chdir(tmp_path)
    blocks = list(code_blocks((ROOT / "docs" / "python-api.md").read_text(), "python"))
    assert len(blocks) == 3
    namespace: dict[str, object] = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        for block in blocks:
            exec(compile(block, "docs/python-api.md", "exec"), namespace)
    assert (tmp_path / "runs" / "demo-notebook" / "report.html").is_file()
    assert "policies; 2 algorithms" in out.getvalue() and "mean_abs_shap" in out.getvalue()
