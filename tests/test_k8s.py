"""k8s/rayjob-paper.yaml against KubeRay's RayJob schema (vendored, tests/data/kuberay/), the
rules KubeRay's operator adds, and the project's own files (cluster.yaml's images, the job script).

The API server validates a RayJob against the CRD's OpenAPI schema but prunes fields the schema
does not know, silently; ``kubectl apply --validate=strict`` refuses them. Both are checked here.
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
import ray
import yaml

from shaprl_ray.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data" / "kuberay"
SCHEMA = json.loads((DATA / "ray.io_rayjobs.v1.schema.json").read_text())
# KubeRay's MaxRayJobNameLength (ray-operator/controllers/ray/utils/constant.go): 53 - 6.
MAX_NAME = 47


@pytest.fixture
def manifest() -> dict[str, Any]:
    return yaml.safe_load((REPO / "k8s" / "rayjob-paper.yaml").read_text())


def unknown_fields(value: Any, schema: dict[str, Any], path: str = "") -> list[str]:
    """Paths in ``value`` that ``schema`` declares nowhere (what the API server would prune)."""
    if schema.get("x-kubernetes-preserve-unknown-fields"):
        return []
    found = []
    if isinstance(value, dict) and "properties" in schema:
        for key, item in value.items():
            if key not in schema["properties"]:
                found.append(f"{path}.{key}")
            else:
                found += unknown_fields(item, schema["properties"][key], f"{path}.{key}")
    elif isinstance(value, dict) and isinstance(schema.get("additionalProperties"), dict):
        for key, item in value.items():
            found += unknown_fields(item, schema["additionalProperties"], f"{path}.{key}")
    elif isinstance(value, list) and "items" in schema:
        for i, item in enumerate(value):
            found += unknown_fields(item, schema["items"], f"{path}[{i}]")
    return found


def operator_problems(job: dict[str, Any]) -> list[str]:
    """What KubeRay's ValidateRayJobSpec/Metadata refuse (ray-operator/controllers/ray/utils/
    validation.go), for the fields this project sets."""
    spec, problems = job["spec"], []
    name = job["metadata"]["name"]
    if len(name) > MAX_NAME or not re.fullmatch(r"[a-z]([-a-z0-9]*[a-z0-9])?", name):
        problems.append("metadata.name: not a DNS-1035 label of at most 47 characters")
    if spec.get("suspend") and not spec.get("shutdownAfterJobFinishes"):
        problems.append("suspend needs shutdownAfterJobFinishes")
    if spec.get("submissionMode") == "SidecarMode":
        if "submitterPodTemplate" in spec or "submitterConfig" in spec:
            problems.append("SidecarMode takes no submitter pod")
        if spec["rayClusterSpec"]["headGroupSpec"]["template"]["spec"].get("restartPolicy", "Never") != "Never":
            problems.append("SidecarMode: the head's restartPolicy must be Never or unset")
    if spec.get("submissionMode", "K8sJobMode") not in ("K8sJobMode", "HTTPMode", "SidecarMode", "InteractiveMode"):
        problems.append(f"unknown submissionMode {spec['submissionMode']}")
    if spec.get("activeDeadlineSeconds", 1) <= 0 or spec.get("backoffLimit", 0) < 0:
        problems.append("activeDeadlineSeconds must be positive, backoffLimit non-negative")
    try:
        yaml.safe_load(spec.get("runtimeEnvYAML", "") or "{}")
    except yaml.YAMLError:
        problems.append("runtimeEnvYAML is not YAML")
    return problems


def check(job: dict[str, Any]) -> None:
    jsonschema.Draft7Validator(SCHEMA).validate(job)
    assert unknown_fields(job, SCHEMA) == []
    assert operator_problems(job) == []


def test_the_vendored_schema_is_kuberays_release() -> None:
    provenance = (DATA / "README.md").read_text()
    assert re.search(r"release `v\d+\.\d+\.\d+`, commit `[0-9a-f]{40}`", provenance)
    assert re.search(r"sha256 of that upstream file: `[0-9a-f]{64}`", provenance)
    assert {"apiVersion", "kind", "metadata", "spec", "status"} <= set(SCHEMA["properties"])


def test_the_rayjob_passes_kuberays_schema_and_rules(manifest) -> None:
    check(manifest)
    assert (manifest["apiVersion"], manifest["kind"]) == ("ray.io/v1", "RayJob")


def schema_errors(job: dict[str, Any]) -> list[str]:
    return [e.message for e in jsonschema.Draft7Validator(SCHEMA).iter_errors(job)]


# breakage -> (the change, the check that must catch it)
BREAKAGES = {
    "misspelt field (pruned by the API server)": (lambda j: j["spec"].update(backofflimit=3), "unknown"),
    "misspelt nested field": (
        lambda j: j["spec"]["rayClusterSpec"]["workerGroupSpecs"][0].update(maxReplica=3),
        "unknown",
    ),
    "wrong type": (lambda j: j["spec"].update(backoffLimit="3"), "schema"),
    "worker group without a name": (
        lambda j: j["spec"]["rayClusterSpec"]["workerGroupSpecs"][0].pop("groupName"),
        "schema",
    ),
    "name too long for KubeRay": (lambda j: j["metadata"].update(name="shaprl-" + "x" * 41), "operator"),
    "SidecarMode with a submitter pod": (
        lambda j: j["spec"].update(submitterPodTemplate={"spec": {"containers": []}}),
        "operator",
    ),
    "suspended without shutdown": (
        lambda j: j["spec"].update(suspend=True, shutdownAfterJobFinishes=False),
        "operator",
    ),
}
CHECKS = {"schema": schema_errors, "unknown": lambda j: unknown_fields(j, SCHEMA), "operator": operator_problems}


@pytest.mark.parametrize("breakage", list(BREAKAGES))
def test_a_broken_copy_is_refused(manifest, breakage) -> None:
    check(manifest)  # intact, it passes every check; so what fails below is the breakage
    broken = copy.deepcopy(manifest)
    change, caught_by = BREAKAGES[breakage]
    change(broken)
    assert CHECKS[caught_by](broken), f"{caught_by} did not catch: {breakage}"


def test_the_rayjob_runs_the_clusters_images_and_a_valid_sweep(manifest) -> None:
    cluster = yaml.safe_load((REPO / "cluster.yaml").read_text())
    image = cluster["docker"]["image"]
    gpu_image = cluster["available_node_types"]["gpu_worker"]["docker"]["worker_image"]
    spec = manifest["spec"]["rayClusterSpec"]
    assert spec["rayVersion"] == ray.__version__  # the image's Ray is the project's
    # HTTP health probes from Ray 2.53 on (KubeRay's supportsUnifiedHealthCheck); older probes need wget.
    assert tuple(int(x) for x in spec["rayVersion"].split(".")[:2]) >= (2, 53)
    head = spec["headGroupSpec"]
    assert head["rayStartParams"]["num-cpus"] == "0"  # as cluster.yaml's head: no trials there
    assert [c["image"] for c in head["template"]["spec"]["containers"]] == [image]
    groups = {g["groupName"]: g for g in spec["workerGroupSpecs"]}
    assert [c["image"] for c in groups["cpu"]["template"]["spec"]["containers"]] == [image]
    assert [c["image"] for c in groups["gpu"]["template"]["spec"]["containers"]] == [gpu_image]
    assert groups["gpu"]["template"]["spec"]["containers"][0]["resources"]["limits"]["nvidia.com/gpu"] == "1"
    for group in groups.values():  # Ray's CPUs are the pod's, so trials never oversubscribe it
        (container,) = group["template"]["spec"]["containers"]
        assert group["rayStartParams"]["num-cpus"] == container["resources"]["limits"]["cpu"]
    # The entrypoint is the image's own jobs/sweep.py with arguments shaprl sweep accepts, and an
    # --out that every pod sees (a URI: pods share no disk).
    python, script, *args = shlex.split(manifest["spec"]["entrypoint"])
    dockerfile = (REPO / "docker" / "Dockerfile").read_text()
    workdir = re.findall(r"^WORKDIR (\S+)", dockerfile, re.M)[-1]
    assert python == "python" and script == f"{workdir}/jobs/sweep.py" and (REPO / "jobs" / "sweep.py").is_file()
    parsed = build_parser().parse_args(["sweep", *args])
    assert parsed.study == "paper" and re.fullmatch(r"s3://[a-z0-9.-]+/\S+", parsed.out)
