"""What makes a study folder's models safe to load: a seal only the user's own sweeps can make.

An SB3 zip holds pickles, which run code when loaded, so ``--study-dir`` loads a model only when
the row that names it proves that a sweep of this user wrote those very bytes. When a trial's
model is published (:meth:`~shaprl_ray.store.results.ResultStore.put_model`) its row records
the zip's SHA-256 (``model_sha256``) and a seal (``model_seal``): HMAC-SHA256, under the user's
model key, of the zip's file name and that digest. Before loading, :func:`check_model` recomputes
both from the bytes it is about to load:

- a zip changed after its sweep wrote it (tampered, or torn) no longer matches its digest;
- a folder written by anyone else (received, downloaded) carries seals made with another key or
  none, which no row can forge without the key;
- a zip moved under another row's name fails the seal, which covers the name.

The key is 32 random bytes in ``~/.config/shaprl-ray/model-key`` (``$XDG_CONFIG_HOME`` if set;
``$SHAPRL_MODEL_KEY_FILE`` names another file), made, readable by its owner only, by the first
sweep that saves models. A sweep on a cluster seals with its driver's key: load its models where
that key is (the same file, or ``SHAPRL_MODEL_KEY_FILE``), or pass ``--trust-model``.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from shaprl_ray.errors import ShaprlError

KEY_FILE_ENV = "SHAPRL_MODEL_KEY_FILE"


def key_file() -> Path:
    """Where this user's model key lives (see the module docstring)."""
    if os.environ.get(KEY_FILE_ENV):
        return Path(os.environ[KEY_FILE_ENV])
    config = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    return config / "shaprl-ray" / "model-key"


def model_key(create: bool = False) -> bytes | None:
    """This user's model key; with ``create``, made first where there is none; else None."""
    path = key_file()
    try:
        return bytes.fromhex(path.read_text().strip())
    except FileNotFoundError:
        if not create:
            return None
    except ValueError:
        raise ShaprlError(f"{path}: not a shaprl-ray model key (64 hex digits)") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:  # another process made it a moment ago
        return model_key()
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    return model_key()


def seal(name: str, sha256: str, key: bytes) -> str:
    """The seal of the model zip ``name`` with digest ``sha256`` under ``key``."""
    return hmac.new(key, f"{name}\n{sha256}".encode(), hashlib.sha256).hexdigest()


def model_fields(name: str, data: bytes, key: bytes | None) -> dict[str, Any]:
    """What a row records of the model zip ``name`` holding ``data``: its digest and seal."""
    digest = hashlib.sha256(data).hexdigest()
    return {"model_sha256": digest, "model_seal": seal(name, digest, key) if key else None}


def check_model(data: bytes, name: str, row: Mapping[str, Any], where: str) -> None:
    """Raise :class:`ShaprlError` unless ``data``, the zip ``name`` that ``row`` of the study at
    ``where`` names, is what a sweep of this user wrote (see the module docstring)."""
    recorded, sealed = row.get("model_sha256"), row.get("model_seal")
    if not isinstance(recorded, str) or not isinstance(sealed, str):
        raise ShaprlError(
            f"{name}: its row in {where} records no sealed digest (a folder from elsewhere or an earlier "
            "version); pass --trust-model to load it anyway (runs its pickles)"
        )
    digest = hashlib.sha256(data).hexdigest()
    if not hmac.compare_digest(digest, recorded):
        raise ShaprlError(
            f"{name}: its bytes are not those its sweep wrote (SHA-256 differs from its row's); not loaded"
        )
    key = model_key()
    if key is None or not hmac.compare_digest(seal(name, digest, key), sealed):
        raise ShaprlError(
            f"{name}: {where} was not written by a sweep with your model key ({key_file()}): a folder from "
            "elsewhere; pass --trust-model to load it anyway (runs its pickles)"
        )
