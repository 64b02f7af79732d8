"""What the install costs: ``make .venv/.installed`` in a fresh copy of the project, timed, and the venv's size.

    python benchmarks/bench_install.py        # -> benchmarks/results/install.json

The copy holds what the Makefile's install reads (the Makefile, ``pyproject.toml``,
``requirements/``, the package) in a temporary folder, so the timing starts from no venv at all,
as on a fresh machine with the same pip configuration: the wheels come from wherever pip's
configuration points (this project's machines have a local wheel directory; a fresh machine
downloads them, which this does not measure). The size is what ``du`` reports for the venv, and
the wheels' own size is the sum of the installed distributions' RECORD sizes.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "benchmarks" / "results" / "install.json"
COPIED = ("Makefile", "pyproject.toml", "README.md", "requirements", "shaprl_ray")


def _du_bytes(path: Path) -> int:
    """Bytes on disk under ``path`` (``du -s --block-size=1``)."""
    out = subprocess.run(["du", "-s", "--block-size=1", str(path)], check=True, capture_output=True, text=True)
    return int(out.stdout.split()[0])


def _largest(venv: Path, n: int = 5) -> dict[str, float]:
    """The ``n`` largest installed distributions of ``venv``, MB (sum of their files' recorded sizes)."""
    site = next((venv / "lib").glob("python3.*/site-packages"))
    sizes: dict[str, float] = {}
    for dist in metadata.distributions(path=[str(site)]):
        total = sum(f.size or 0 for f in dist.files or [])
        sizes[dist.metadata["Name"]] = total / 1e6
    return dict(sorted(sizes.items(), key=lambda kv: -kv[1])[:n])


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="shaprl-install-") as tmp:
        work = Path(tmp)
        for name in COPIED:
            source = ROOT / name
            if source.is_dir():
                shutil.copytree(source, work / name, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                shutil.copy2(source, work / name)
        # The interpreter this venv was made from (the Makefile's PYTHON), not the venv's own.
        env = {**os.environ, "PYTHON": f"{sys.base_prefix}/bin/python{sys.version_info[0]}.{sys.version_info[1]}"}
        start = time.perf_counter()
        subprocess.run(["make", ".venv/.installed"], cwd=work, env=env, check=True, capture_output=True)
        wall = time.perf_counter() - start
        venv = work / ".venv"
        result: dict[str, Any] = {
            "benchmark": "install",
            "machine": {
                "nproc": os.cpu_count(),
                "platform": platform.platform(),
                "python": subprocess.run(
                    [str(venv / "bin" / "python"), "-V"], capture_output=True, text=True, check=True
                ).stdout.strip(),
                "loadavg_at_end": os.getloadavg(),
                "wheels_from": "pip's configuration on this machine (a local wheel directory), not downloaded",
            },
            "figures": {
                "install_s": wall,
                "venv_gb": _du_bytes(venv) / 1e9,
                "largest_mb": _largest(venv),
            },
        }
        result["figures"]["torch"] = subprocess.run(
            [str(venv / "bin" / "python"), "-c", "import torch; print(torch.__version__)"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    RESULT.write_text(json.dumps(result, indent=2) + "\n")
    print(f"bench_install: {wall:.0f} s, venv {result['figures']['venv_gb']:.1f} GB; {RESULT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
