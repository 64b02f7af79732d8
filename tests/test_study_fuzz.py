"""The study parser never ends in a traceback: random TOML and YAML documents, built from the
study's own keys and values beside random ones, and random bytes, each end either in a valid study
or in one :class:`ShaprlError` line (property-based, with hypothesis)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shaprl_ray.errors import ShaprlError
from shaprl_ray.study.study import PRESETS, Study, dump_toml, load_study, stored_study

#: Keys and values a study file really has (a study's own, and its tables'), so that random
#: documents reach the checks past "unknown key".
KEYS = [*load_study("smoke").to_dict(), "preset"]
TABLE_KEYS = ["cpu", "gpu", "memory", "PPO", "SAC", "A2C", "DDPG", "learning_rate", "n_steps", "enabled", "delta"]
WORDS = [*PRESETS, "PPO", "SAC", "Hopper", "mj2pb", "pb2mj", "twin", "fixed", "paper", "sb3", "sbx", "auto"]

scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(WORDS),
    st.text(max_size=12),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.sampled_from(TABLE_KEYS) | st.text(max_size=6), inner, max_size=4),
    ),
    max_leaves=12,
)
documents = st.one_of(
    st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=8), values, max_size=8),
    # the smoke preset with one or two keys changed: deep into each key's own checks
    st.dictionaries(st.sampled_from(KEYS), values, min_size=1, max_size=2).map(lambda d: {"preset": "smoke", **d}),
)

FAST = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _parses_or_refuses_in_one_line(suffix: str, data: bytes) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"study{suffix}"
        path.write_bytes(data)
        try:
            assert isinstance(load_study(path), Study)
        except ShaprlError as exc:
            message = str(exc)
            assert message and "\n" not in message, repr(message)


def _toml(document: dict[str, Any]) -> bytes | None:
    try:
        return dump_toml(document).encode()
    except (ShaprlError, UnicodeEncodeError):  # a value TOML cannot hold (a NaN's repr is TOML's nan)
        return None


@FAST
@given(documents)
def test_a_random_toml_study_is_a_study_or_one_line(document: dict[str, Any]) -> None:
    """Random TOML study files (hypothesis) end in a study or one ShaprlError line, never a traceback."""
    text = _toml(document)
    if text is not None:
        _parses_or_refuses_in_one_line(".toml", text)


@FAST
@given(documents | values)
def test_a_random_yaml_study_is_a_study_or_one_line(document: Any) -> None:
    """Random YAML documents, tables or not, end in a study or one ShaprlError line."""
    _parses_or_refuses_in_one_line(
        ".yaml", yaml.safe_dump(document, allow_unicode=True).encode("utf-8", "surrogatepass")
    )


@FAST
@given(st.binary(max_size=200), st.sampled_from([".toml", ".yaml"]))
def test_random_bytes_are_a_study_or_one_line(data: bytes, suffix: str) -> None:
    """Random bytes as a study file (not UTF-8, not TOML) end in one line naming the file."""
    _parses_or_refuses_in_one_line(suffix, data)


@FAST
@given(documents)
def test_a_random_stored_study_is_a_study_or_one_line(document: dict[str, Any]) -> None:
    """A random stored study.toml (a folder's) is a study or one line naming the folder's file."""
    text = _toml(document)
    if text is None:
        return
    try:
        assert isinstance(stored_study(text.decode(), "runs/x"), Study)
    except ShaprlError as exc:
        assert "\n" not in str(exc)
