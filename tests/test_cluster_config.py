"""cluster.yaml against Ray's own cluster-config schema and checks, and against the project's files.

``ray up`` runs ``prepare_config`` (merge with the provider's defaults) and ``validate_config``
(``ray-schema.json`` plus cross-field rules) before it calls AWS; these tests run the same two.
"""

from __future__ import annotations

import copy
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import ray.autoscaler
import yaml
from ray.autoscaler._private.util import prepare_config, validate_config
from ray.scripts.scripts import start as ray_start
from test_docker import DOCKERFILE, dockerfile_instructions, makefile_install, makefile_pip_installs, pip_install_spec

REPO = Path(__file__).resolve().parents[1]
SCHEMA = json.loads((Path(ray.autoscaler.__file__).parent / "ray-schema.json").read_text())


@pytest.fixture
def config() -> dict[str, Any]:
    return yaml.safe_load((REPO / "cluster.yaml").read_text())


def ray_up_checks(config: dict[str, Any]) -> None:
    """What ``ray up`` checks before it contacts the cloud: the raw file, then the merged one."""
    jsonschema.validate(config, SCHEMA)
    validate_config(prepare_config(copy.deepcopy(config)))


def ray_start_args(commands: list[str]) -> list[str]:
    """The arguments of the one ``ray start`` among COMMANDS (``ulimit ...;`` prefixes dropped)."""
    starts = [shlex.split(part) for cmd in commands for part in cmd.split(";") if "ray start" in part]
    assert len(starts) == 1, commands
    assert starts[0][:2] == ["ray", "start"]
    return starts[0][2:]


def test_cluster_yaml_passes_rays_schema_and_config_checks(config) -> None:
    ray_up_checks(config)
    assert config["provider"]["type"] == "aws"


def _worker(config: dict[str, Any]) -> dict[str, Any]:
    return config["available_node_types"]["cpu_worker"]


BREAKAGES = {
    "unknown top-level key": (lambda c: c.update(workers=3), jsonschema.ValidationError),
    "wrong type": (lambda c: c.update(max_workers="20"), jsonschema.ValidationError),
    "misspelt docker key": (lambda c: c["docker"].update(imag="x"), jsonschema.ValidationError),
    "fractional CPUs": (lambda c: _worker(c).update(resources={"CPU": 16.5}), jsonschema.ValidationError),
    "node type without node_config": (lambda c: _worker(c).pop("node_config"), jsonschema.ValidationError),
    "unknown head node type": (lambda c: c.update(head_node_type="no-such-type"), ValueError),
    "min_workers above max_workers": (
        lambda c: (_worker(c).update(min_workers=3), c.update(max_workers=2)),
        ValueError,
    ),
}


@pytest.mark.parametrize("breakage", list(BREAKAGES))
def test_a_broken_copy_is_rejected(config, breakage) -> None:
    ray_up_checks(config)  # intact, it passes; so the error below is the breakage's
    broken = copy.deepcopy(config)
    change, error = BREAKAGES[breakage]
    change(broken)
    with pytest.raises(error):
        ray_up_checks(broken)


def test_head_autoscaling_cpu_workers_and_gpu_workers(config) -> None:
    types = config["available_node_types"]
    head = types[config["head_node_type"]]
    assert head["resources"] == {"CPU": 0}  # trials never land on the head
    assert set(types) == {config["head_node_type"], "cpu_worker", "gpu_worker"}
    cpu, gpu = types["cpu_worker"], types["gpu_worker"]
    for worker in (cpu, gpu):
        assert worker["min_workers"] == 0 and 0 < worker["max_workers"] <= config["max_workers"]
        # Workers write their rows to S3 themselves, so they need an instance profile of their own.
        assert "IamInstanceProfile" in worker["node_config"]
    assert cpu["resources"]["CPU"] > 0 and not cpu["resources"].get("GPU")
    assert re.fullmatch(r"c[67]i\.\d*x?large", cpu["node_config"]["InstanceType"])
    assert gpu["resources"]["GPU"] >= 1 and gpu["resources"]["CPU"] > 0
    assert re.fullmatch(r"g[56]\.\d*x?large", gpu["node_config"]["InstanceType"])  # NVIDIA A10G / L4


def test_volumes_hold_the_default_ami_as_rays_own_defaults_do(config) -> None:
    # No ImageId: Ray launches its Deep Learning AMI, whose snapshot outgrew 100 GB; a smaller
    # volume fails the launch (InvalidBlockDeviceMapping). Ray's AWS defaults size it.
    defaults = yaml.safe_load((Path(ray.autoscaler.__file__).parent / "aws" / "defaults.yaml").read_text())
    [ray_default] = {
        m["Ebs"]["VolumeSize"]
        for t in defaults["available_node_types"].values()
        for m in t["node_config"].get("BlockDeviceMappings", [])
    }
    for name, node_type in config["available_node_types"].items():
        assert "ImageId" not in node_type["node_config"], name
        sizes = [m["Ebs"]["VolumeSize"] for m in node_type["node_config"]["BlockDeviceMappings"]]
        assert sizes and min(sizes) >= ray_default, name


IMAGE_TAG = re.compile(r"(?P<repo>ghcr\.io/[\w.\-/]+):git-(?P<sha>[0-9a-f]{12})")


def test_images_are_pinned_to_a_commit_and_built_as_documented(config) -> None:
    image, gpu_image = config["docker"]["image"], config["available_node_types"]["gpu_worker"]["docker"]["worker_image"]
    match = IMAGE_TAG.fullmatch(image)
    assert match, f"{image}: not tagged with the commit it was built from (git-<12 hex digits>), a tag nobody moves"
    assert gpu_image == f"{image}-cu126"  # the same commit's CUDA build
    assert config["docker"]["pull_before_run"] is False  # nothing to pull again: the tag never moves
    # The repository is the one the README and the Dockerfile document (they build :latest locally).
    documented = {m.split(":")[0] for m in re.findall(r"ghcr\.io/[\w.\-/]+:[\w.\-]+", (REPO / "README.md").read_text())}
    assert documented == {match["repo"]}
    assert match["repo"] in DOCKERFILE.read_text()
    # The header documents how to build both from that commit.
    header = (REPO / "cluster.yaml").read_text()
    builds = [shlex.split(line.lstrip("# ")) for line in header.splitlines() if "docker build" in line]
    assert [b[b.index("-t") + 1] for b in builds] == [image, gpu_image]
    assert f"git checkout {match['sha']}" in header
    cuda_args = [a.split("=", 1) for a in builds[1][builds[1].index("--build-arg") + 1 :: 2] if "=" in a]
    assert ["TORCH", "cu126"] in cuda_args
    shallow = subprocess.run(["git", "rev-parse", "--is-shallow-repository"], cwd=REPO, capture_output=True, text=True)
    if shallow.returncode != 0 or shallow.stdout.strip() != "false":
        pytest.skip("no full git history here to find the image's commit in")
    kind = subprocess.run(["git", "cat-file", "-t", match["sha"]], cwd=REPO, capture_output=True, text=True)
    assert kind.stdout.strip() == "commit", f"{match['sha']} is no commit of this repository"
    # What goes into the image is what this checkout has: a study's last worker runs its first's.
    inputs = ["docker/Dockerfile", "requirements/lock.txt", "requirements/pip.in"]
    changed = subprocess.run(
        ["git", "diff", "--name-only", match["sha"], "--", *inputs], cwd=REPO, capture_output=True, text=True
    )
    assert changed.returncode == 0 and not changed.stdout.strip(), (
        f"the image's inputs changed since {match['sha']} ({changed.stdout.split()}): build and push new images "
        "from the commit that changed them and put its hash in cluster.yaml and k8s/rayjob-paper.yaml"
    )


def test_the_cuda_build_argument_is_the_dockerfiles() -> None:
    args = {re.split(r"[=\s]", a, maxsplit=1)[0] for op, a in dockerfile_instructions() if op == "ARG"}
    if "TORCH" not in args:
        pytest.skip("docker/Dockerfile has no TORCH build argument yet (it comes with the image branch)")
    builds = [line for line in (REPO / "cluster.yaml").read_text().splitlines() if "--build-arg" in line]
    assert builds and all(re.findall(r"--build-arg (\w+)=", line)[0] in args for line in builds)


def test_every_node_mounts_the_shared_folder_at_the_same_path(config) -> None:
    # The analysis and validation jobs name /mnt/shared; it must be the same file system on every
    # host, and inside every container at the same path.
    mounts = [c for c in config["initialization_commands"] if "mount -t nfs4" in c]
    assert len(mounts) == 1 and re.search(r"\.efs\.[\w-]+\.amazonaws\.com:/ /mnt/shared\)", mounts[0])
    assert "-v /mnt/shared:/mnt/shared" in config["docker"]["run_options"]
    assert "/mnt/shared/" in (REPO / "jobs" / "validate.py").read_text()


def test_container_runs_bash_despite_the_images_entrypoint(config) -> None:
    # The launcher starts `docker run ... IMAGE bash`; with ENTRYPOINT ["shaprl"] that would run
    # `shaprl bash` and the container would exit at once.
    entrypoints = [args for op, args in dockerfile_instructions() if op == "ENTRYPOINT"]
    assert entrypoints and json.loads(entrypoints[-1]) == ["shaprl"]
    options = shlex.split(" ".join(config["docker"]["run_options"]))
    assert "--entrypoint=" in options


def test_head_starts_ray_for_the_autoscaler_and_workers_connect_to_it(config) -> None:
    head_cmds, worker_cmds = config["head_start_ray_commands"], config["worker_start_ray_commands"]
    assert head_cmds[0] == "ray stop" and worker_cmds[0] == "ray stop"
    # Parsed by `ray start`'s own command line, so a misspelt flag fails here, not on the cluster.
    head = ray_start.make_context("start", ray_start_args(head_cmds)).params
    worker = ray_start.make_context("start", ray_start_args(worker_cmds)).params
    assert head["head"] and head["autoscaling_config"] == "~/ray_bootstrap_config.yaml"
    assert head["dashboard_host"] == "127.0.0.1"  # loopback only: `ray dashboard` tunnels to it
    assert not worker["head"]
    assert worker["address"] == f"$RAY_HEAD_IP:{head['port']}"  # the launcher sets RAY_HEAD_IP


def test_setup_installs_like_the_makefile_into_the_images_checkout(config) -> None:
    installs = [
        pip_install_spec(part)
        for cmd in config["setup_commands"]
        for part in re.split(r"\|\||&&|\(|\)", cmd)
        if "pip install" in part
    ]
    torch_first = [p for p in makefile_pip_installs() if any(r.startswith("torch==") for r in p.requirements)][:1]
    assert installs == [*torch_first, makefile_install()]
    # The working dir is mounted where the image installed the project (editable).
    workdir = [args for op, args in dockerfile_instructions() if op == "WORKDIR"][-1]
    env = re.search(r"HOME=(\S+)", " ".join(args for op, args in dockerfile_instructions() if op == "ENV"))
    assert env is not None, "the Dockerfile sets no HOME"
    home = env.group(1)
    assert config["file_mounts"] == {"~/shaprl-ray": "."}
    assert workdir == f"{home}/shaprl-ray"
    assert {".venv", "runs", ".git"} <= set(config["rsync_exclude"])


def test_every_container_names_its_own_image_for_the_rows(config) -> None:
    # docker.run_options apply everywhere; a node type's docker keys replace the global ones
    # (Ray's autoscaler: docker_config.update(node type's docker)), so each node's SHAPRL_IMAGE is
    # read from the keys its container gets.
    def env(options: list[str]) -> str | None:
        found = [o.split("=", 2)[2] for o in options if o.startswith("--env=SHAPRL_IMAGE=")]
        return found[-1] if found else None

    for name, node in config["available_node_types"].items():
        docker = {**config["docker"], **node.get("docker", {})}
        head = name == config["head_node_type"]
        image = docker.get("head_image" if head else "worker_image", docker["image"])
        options = docker.get("run_options", []) + docker.get("head_run_options" if head else "worker_run_options", [])
        assert env(options) == image, name


def test_rows_name_the_commit_and_the_image_they_were_made_with(tmp_path: Path) -> None:
    probe = "from shaprl_ray.common import code_provenance; import json; print(json.dumps(code_provenance()))"

    def provenance(cwd: Path, **env: str) -> dict[str, Any]:
        clean = {k: v for k, v in os.environ.items() if not k.startswith("SHAPRL_")}
        done = subprocess.run(
            [sys.executable, "-c", probe], cwd=cwd, env={**clean, **env}, capture_output=True, text=True, check=True
        )
        return json.loads(done.stdout)

    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    here = provenance(REPO, SHAPRL_IMAGE="ghcr.io/shaprl/shaprl-ray:git-000000000000")
    assert here["code_commit"].removesuffix("-dirty") == head.strip()[:12]  # the checkout's, whatever the image's
    assert here["image"] == "ghcr.io/shaprl/shaprl-ray:git-000000000000"
    # A copy without .git (an image's checkout): the commit the environment names, or none.
    shutil.copytree(REPO / "shaprl_ray", tmp_path / "shaprl_ray", ignore=shutil.ignore_patterns("__pycache__"))
    assert provenance(tmp_path, SHAPRL_GIT_COMMIT="4e97a7f2e24c") == {"code_commit": "4e97a7f2e24c", "image": None}
    assert provenance(tmp_path) == {"code_commit": None, "image": None}
