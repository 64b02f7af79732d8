"""Build docker/Dockerfile with podman on a machine without Docker Hub or a Docker engine.

The image is the one a Docker user builds (same Dockerfile, same lock); only two inputs come from
this machine instead of the internet's defaults: the base, Debian bookworm plus Debian's own
Python 3.11 made with debootstrap from Debian's mirror, and torch's CPU wheel that pip finds here,
put into the build context (docker/wheels/). Everything else comes from PyPI inside the build.

    python docker/image.py base            # localhost/shaprl-base:bookworm-py311 (needs root)
    python docker/image.py build           # localhost/shaprl-ray:local from it
    python docker/image.py build --base python:3.11-slim --torch-index https://download.pytorch.org/whl/cpu

podman runs with runc and cgroupfs (crun refuses this machine's hybrid cgroups) and with ulimits
no higher than this process's hard limits (podman's defaults exceed what a sandbox allows).
tests/test_docker.py uses the same functions for the image stage of CI (.ci/image).
"""

from __future__ import annotations

import argparse
import glob
import os
import resource
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOCKERFILE = REPO / "docker" / "Dockerfile"
WHEELS = REPO / "docker" / "wheels"
BASE = "localhost/shaprl-base:bookworm-py311"
IMAGE = "localhost/shaprl-ray:local"
DEBIAN_MIRROR = "http://deb.debian.org/debian"
# What python:3.11-slim offers the Dockerfile: python3 with its venv module (Debian's is a
# package of its own). The base's image config mirrors python:3.11-slim's.
BASE_PACKAGES = ("python3", "python3-venv")
BASE_CONFIG = (
    "ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
    "ENV LANG=C.UTF-8",
    'CMD ["/bin/bash"]',
)
CA_BUNDLE = Path("/etc/ssl/certs/ca-certificates.crt")


class ImageError(RuntimeError):
    """A step of making or running the image failed; the message says which and why."""


def podman() -> list[str]:
    """The podman command line every call starts with."""
    return ["podman", "--runtime", "runc", "--cgroup-manager", "cgroupfs"]


# Highest ulimits a container asks for: Ray's GCS wants many files open (cluster.yaml asks 65536),
# and every Ray process's threads count against nproc. 32768 is podman's own default for builds;
# this machine's sandbox refused 65536 processes although its hard limit is higher.
ULIMIT_CAPS = {"nofile": 65536, "nproc": 32768}


def ulimits() -> list[str]:
    """``--ulimit`` options no higher than this process's hard limits: a container may not exceed them."""
    options = []
    for name, limit in (("nofile", resource.RLIMIT_NOFILE), ("nproc", resource.RLIMIT_NPROC)):
        hard = resource.getrlimit(limit)[1]
        value = ULIMIT_CAPS[name] if hard == resource.RLIM_INFINITY else min(hard, ULIMIT_CAPS[name])
        options += ["--ulimit", f"{name}={value}:{value}"]
    return options


def run(argv: list[str], timeout: float, what: str, **kwargs) -> subprocess.CompletedProcess[str]:
    """Run ARGV; on failure raise ImageError naming WHAT with the end of its output."""
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, **kwargs)
    except subprocess.TimeoutExpired as exc:
        raise ImageError(f"{what}: no answer in {timeout:.0f} s") from exc
    if done.returncode != 0:
        tail = (done.stdout + done.stderr).strip()[-3000:]
        raise ImageError(f"{what} failed (exit {done.returncode}):\n{tail}")
    return done


def podman_problem() -> str | None:
    """Why podman cannot run containers here, or None if it can."""
    for tool in ("podman", "runc"):
        if shutil.which(tool) is None:
            return f"no {tool} binary (Debian: apt-get install podman runc)"
    info = subprocess.run(
        [*podman(), "info", "--format", "{{.Host.OCIRuntime.Name}}"], capture_output=True, text=True, timeout=120
    )
    if info.returncode != 0:
        return "`podman info` failed: " + ((info.stderr.strip().splitlines() or ["?"])[-1])
    return None


def image_exists(tag: str) -> bool:
    return subprocess.run([*podman(), "image", "exists", tag], timeout=60).returncode == 0


def image_id(tag: str) -> str | None:
    done = subprocess.run(
        [*podman(), "image", "inspect", "--format", "{{.Id}}", tag], capture_output=True, text=True, timeout=60
    )
    return done.stdout.strip() if done.returncode == 0 else None


def drop_replaced(old: str | None, tag: str) -> None:
    """Remove the image TAG named before it was rebuilt, unless something still uses it."""
    if old and old != image_id(tag):
        subprocess.run([*podman(), "rmi", old], capture_output=True, timeout=120)


def make_base(tag: str = BASE, mirror: str = DEBIAN_MIRROR) -> str:
    """Debian bookworm (minbase) with Debian's Python 3.11, imported into podman as TAG.

    debootstrap needs root; the image is plain Debian, no Docker Hub layer in it.
    """
    if shutil.which("debootstrap") is None:
        raise ImageError("no debootstrap binary (Debian: apt-get install debootstrap)")
    if os.geteuid() != 0:
        raise ImageError("debootstrap needs root; as another user pass a base image (--base)")
    with tempfile.TemporaryDirectory(prefix="shaprl-base-") as tmp:
        root = Path(tmp) / "rootfs"
        run(
            ["debootstrap", "--variant=minbase", f"--include={','.join(BASE_PACKAGES)}", "bookworm", str(root), mirror],
            timeout=900,
            what="debootstrap",
        )
        # The downloaded packages, package lists and apt's caches are debootstrap's, not the image's.
        for pattern in ("var/cache/apt/archives/*.deb", "var/cache/apt/*.bin", "var/lib/apt/lists/*"):
            for leftover in glob.glob(str(root / pattern)):
                Path(leftover).unlink() if Path(leftover).is_file() else shutil.rmtree(leftover)
        tar = Path(tmp) / "rootfs.tar"
        run(["tar", "--numeric-owner", "-C", str(root), "-cf", str(tar), "."], timeout=600, what="tar of the base")
        changes = [arg for change in BASE_CONFIG for arg in ("--change", change)]
        old = image_id(tag)
        run([*podman(), "import", *changes, str(tar), tag], timeout=600, what="podman import")
        drop_replaced(old, tag)
    return tag


def place_local_torch_wheel(folder: Path = WHEELS) -> Path:
    """Put the CPU torch wheel of the locked release that pip finds on this machine into FOLDER.

    ``pip download --no-index`` looks only where pip's own configuration points (its
    find-links), so this takes the local file and never an index's CUDA build.
    """
    release = next(
        line.split("==", 1)[1].strip()
        for line in (REPO / "requirements" / "lock.txt").read_text().splitlines()
        if line.startswith("torch==")
    )
    before = set(folder.glob("*.whl"))
    found = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "download",
            "-q",
            "--no-deps",
            "--no-index",
            "-d",
            str(folder),
            f"torch=={release}+cpu",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    placed = sorted(set(folder.glob("*.whl")) - before)
    if found.returncode != 0 or len(placed) != 1:
        raise ImageError(f"torch=={release}+cpu: no local wheel in pip's find-links; pass --torch-index")
    return placed[0]


def build(tag: str = IMAGE, base: str = BASE, torch_index: str | None = None, timeout: float = 3600) -> str:
    """Build docker/Dockerfile as TAG from BASE.

    Without TORCH_INDEX, the CPU torch wheel pip finds on this machine goes into the build context
    (docker/wheels/, removed again afterwards). Where this machine's TLS traffic is re-signed by
    a local CA (a sandbox's egress proxy), pip in the build needs that CA: this machine's CA bundle
    is mounted for the build's RUN steps only (podman build -v), never stored in the image.
    """
    args = ["--build-arg", f"BASE_IMAGE={base}"]
    placed: Path | None = None
    if torch_index is None:
        placed = place_local_torch_wheel()
        args += ["--build-arg", "TORCH_INDEX="]
    else:
        args += ["--build-arg", f"TORCH_INDEX={torch_index}"]
    # Over the base's own bundle, which the image keeps: a mount over an existing file leaves no
    # trace in the layers, and pip (Debian's, and pip >= 24.2 through truststore) reads that file.
    mounts = ["-v", f"{CA_BUNDLE}:{CA_BUNDLE}:ro"] if CA_BUNDLE.is_file() else []
    old = image_id(tag)
    try:
        run(
            [*podman(), "build", "-f", str(DOCKERFILE), "-t", tag, *args, *mounts, *ulimits(), str(REPO)],
            timeout=timeout,
            what="podman build",
        )
        drop_replaced(old, tag)
    finally:
        if placed is not None:
            placed.unlink(missing_ok=True)
    return tag


def image_size(tag: str) -> int:
    """The image's size in bytes, as `podman image inspect` reports it."""
    return int(
        run(
            [*podman(), "image", "inspect", "--format", "{{.Size}}", tag], timeout=60, what="podman image inspect"
        ).stdout.strip()
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="docker/image.py", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("base", help="make the Debian base from Debian's mirror (root)").add_argument("--tag", default=BASE)
    b = sub.add_parser("build", help="build the image")
    b.add_argument("--tag", default=IMAGE)
    b.add_argument("--base", default=None, help=f"base image (default: {BASE}, made first if missing)")
    b.add_argument(
        "--torch-index", default=None, help="PyTorch's index of the CPU build (default: this machine's wheel)"
    )
    args = parser.parse_args(argv)
    try:
        problem = podman_problem()
        if problem:
            raise ImageError(f"podman cannot run here: {problem}")
        if args.command == "base":
            print(make_base(args.tag))
            return 0
        base = args.base or BASE
        if args.base is None and not image_exists(BASE):
            make_base(BASE)
        tag = build(args.tag, base, args.torch_index)
        print(f"{tag}: {image_size(tag) / 1e9:.2f} GB")
        return 0
    except ImageError as exc:
        print(f"docker/image.py {args.command}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
