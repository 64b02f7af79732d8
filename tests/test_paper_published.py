"""The paper's claims judged with their uncertainty (``analysis/paper_published.py``)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("paper_published", REPO / "analysis" / "paper_published.py")
assert _spec is not None and _spec.loader is not None
paper = importlib.util.module_from_spec(_spec)
sys.modules["paper_published"] = paper  # its dataclasses look their module up
_spec.loader.exec_module(paper)


def test_each_claim_renders_its_interval_its_adjusted_p_and_what_it_could_have_detected() -> None:
    from test_claims import _summary  # the claims' minimal summary

    from shaprl_ray.analysis.summary import ClaimRecord, ClaimsSection

    base: dict[str, Any] = {
        "pattern": "3",
        "kind": "sensitivity",
        "statistic": "margin",
        "method": "bootstrap over configurations",
    }
    claims = [
        ClaimRecord(
            **base,
            claim="A first",
            estimate=0.02,
            low=-0.03,
            high=0.07,
            draws=999,
            exceed=200,
            p=0.2,
            p_adjusted=0.4,
            detectable=0.0612,
            verdict="not shown",
            rank_low=1,
            rank_high=2,
        ),
        ClaimRecord(
            **base,
            claim="C last",
            estimate=0.2,
            low=0.1,
            high=0.3,
            draws=999,
            exceed=0,
            p=0.001,
            p_adjusted=0.002,
            detectable=0.06,
            verdict="holds",
            rank_low=1,
            rank_high=1,
        ),
    ]
    summary = _summary().model_copy(update={"claims": ClaimsSection(alpha=0.05, draws=999, claims=claims)})
    table = "\n".join(paper.claims_table(summary))
    assert "across all 2 claims" in table
    assert "margin: 0.02 [-0.03, 0.07], rank [1, 2]" in table and "p 0.20 (200 of 999)" in table
    assert "not shown (Holm p 0.4; 0.0612 would have been found)" in table
    assert "holds (Holm p 0.002)" in table and "<= 0.0010 (0 of 999)" in table
