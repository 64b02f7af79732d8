"""cluster.yaml against Ray's own cluster-config schema and checks, and against the project's files.

``ray up`` runs ``prepare_config`` (merge with the provider's defaults) and ``validate_config``
(``ray-schema.json`` plus cross-field rules) before it calls AWS; these tests run the same two.
"""

from __future__ import annotations

import copy
import json
import re
import shlex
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


def test_head_and_autoscaling_cpu_workers(config) -> None:
    types = config["available_node_types"]
    head = types[config["head_node_type"]]
    workers = [t for name, t in types.items() if name != config["head_node_type"]]
    assert head["resources"] == {"CPU": 0}  # trials never land on the head
    assert len(workers) == 1
    worker = workers[0]
    assert worker["min_workers"] == 0 and 0 < worker["max_workers"] <= config["max_workers"]
    assert worker["resources"]["CPU"] > 0 and not worker["resources"].get("GPU")
    assert re.fullmatch(r"c[67]i\.\d*x?large", worker["node_config"]["InstanceType"])
    # Workers write their rows to S3 themselves, so they need an instance profile of their own.
    assert "IamInstanceProfile" in worker["node_config"]


def test_image_is_the_one_the_readme_documents(config) -> None:
    image = config["docker"]["image"]
    documented = set(re.findall(r"ghcr\.io/[\w.\-/]+:[\w.\-]+", (REPO / "README.md").read_text()))
    assert documented, "README.md names no image; it should document " + image
    assert documented == {image}
    assert image in DOCKERFILE.read_text()  # the build command in docker/Dockerfile's header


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
    assert head["dashboard_host"] == "0.0.0.0"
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
