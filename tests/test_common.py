"""The helpers every layer shares."""

from __future__ import annotations

import pytest

from shaprl_ray.common import markdown_table


def test_a_markdown_table_aligns_numbers_right_and_refuses_a_bad_alignment() -> None:
    text = markdown_table(["task", "return", "note"], [["Hopper", 1853.3, "twin"], ["Reacher", -14, ""]], "lrl")
    assert text.splitlines() == [
        "| task | return | note |",
        "|---|---:|---|",
        "| Hopper | 1853.3 | twin |",
        "| Reacher | -14 |  |",
    ]
    assert markdown_table(["a", "b", "c"], []).splitlines()[1] == "|---|---:|---:|"  # numbers right by default
    with pytest.raises(ValueError, match="2 columns, the header 3"):
        markdown_table(["a", "b", "c"], [], "lr")
