"""Compare two ``summary.json`` files number by number: did a change of code change a result?

    python analysis/compare_summaries.py BEFORE/summary.json AFTER/summary.json [--tolerance 0]

Prints every value that differs (beyond ``--tolerance``, relative) and every value only one of the
two has, and exits 1 if a value present in both differs. Wall times (``timing``), the dataset's
path and the provenance (who ran it, when) are not results and are left out; so are the schema
version and the figure names (summaries before schema version 3 list the report's figures).
Summaries written before the summary schema had a version (shaprl-ray 0.1) are read with their old
names: a surrogate's and a selection's ``kind`` (now ``scope_type`` and ``goal``), and a
nearest measured configuration's hyperparameters at the top level (now under ``config``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from shaprl_ray.vocab import HYPERPARAMETERS

NOT_RESULTS = ("timing", "dataset", "provenance", "schema_version", "figures")


def upgrade(summary: dict[str, Any]) -> dict[str, Any]:
    """A summary of shaprl-ray 0.1 in today's names (see the module docstring); others unchanged."""
    if "schema_version" in summary:
        return summary
    summary = json.loads(json.dumps(summary))
    for s in summary.get("surrogates", []):
        s["scope_type"] = s.pop("kind")
    for sel in summary.get("selections", []):
        sel["goal"] = sel.pop("kind")
        for c in sel["closest"]:
            c["config"] = {h: c.pop(h) for h in HYPERPARAMETERS if h in c}
    sens = summary.get("sensitivity")
    if sens and not sens.get("settings"):
        sens["settings"] = None
    return summary


def differences(before: Any, after: Any, tolerance: float, path: str = "") -> tuple[list[str], list[str]]:
    """(values that differ, values only one side has), each as ``path: before -> after``."""
    changed: list[str] = []
    one_sided: list[str] = []
    if isinstance(before, dict) and isinstance(after, dict):
        for key in sorted(set(before) | set(after)):
            where = f"{path}.{key}" if path else key
            if not path and key in NOT_RESULTS:
                continue
            if key not in before or key not in after:
                one_sided.append(f"{where}: only in {'after' if key in after else 'before'}")
                continue
            c, o = differences(before[key], after[key], tolerance, where)
            changed += c
            one_sided += o
    elif isinstance(before, list) and isinstance(after, list):
        if len(before) != len(after):
            changed.append(f"{path}: {len(before)} items -> {len(after)} items")
        for i, (b, a) in enumerate(zip(before, after, strict=False)):
            c, o = differences(b, a, tolerance, f"{path}[{i}]")
            changed += c
            one_sided += o
    elif isinstance(before, (int, float)) and isinstance(after, (int, float)) and not isinstance(before, bool):
        if abs(before - after) > tolerance * max(abs(before), abs(after)):
            changed.append(f"{path}: {before!r} -> {after!r}")
    elif before != after:
        changed.append(f"{path}: {before!r} -> {after!r}")
    return changed, one_sided


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--tolerance", type=float, default=0.0, help="relative difference that counts as equal")
    args = parser.parse_args(argv)
    before, after = (upgrade(json.loads(p.read_text())) for p in (args.before, args.after))
    changed, one_sided = differences(before, after, args.tolerance)
    for line in one_sided:
        print(f"  {line}")
    for line in changed:
        print(f"! {line}")
    print(f"{len(changed)} value(s) differ, {len(one_sided)} present on one side only")
    return 1 if changed else 0


if __name__ == "__main__":
    sys.exit(main())
