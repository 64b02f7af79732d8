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


SHAPES = yaml.safe_load((REPO / "k8s" / "node-shapes.yaml").read_text())


def allocatable(shape: dict[str, Any]) -> tuple[float, float]:
    """CPUs and GiB a node of ``shape`` gives its pods (k8s/node-shapes.yaml: the EKS AMI's reservations)."""
    steps = [(1, 0.06), (1, 0.01), (2, 0.005), (float("inf"), 0.0025)]  # (cores, reserved share of each)
    reserved, left = 0.0, float(shape["vcpus"])
    for cores, share in steps:
        reserved += min(left, cores) * share
        left -= min(left, cores)
    memory_mib = shape["memory_gib"] * 1024 * SHAPES["kernel_memory_fraction"]
    memory_mib -= 255 + 11 * shape["max_pods"] + SHAPES["eviction_mib"]
    return shape["vcpus"] - reserved, memory_mib / 1024


def quantity(value: str) -> float:
    """A Kubernetes CPU (``"7"``, ``"500m"``) or memory (``26Gi``, ``512Mi``) quantity, in CPUs or GiB."""
    units = {"m": 1e-3, "Gi": 1.0, "Mi": 1 / 1024, "G": 1e9 / 2**30, "M": 1e6 / 2**30}
    number, unit = re.fullmatch(r"([\d.]+)([A-Za-z]*)", str(value)).groups()  # type: ignore[union-attr]
    return float(number) * units.get(unit, 1.0)


def groups(manifest: dict[str, Any]) -> dict[str, dict[str, Any]]:
    spec = manifest["spec"]["rayClusterSpec"]
    return {"head": spec["headGroupSpec"], **{g["groupName"]: g for g in spec["workerGroupSpecs"]}}


def misfits(manifest: dict[str, Any]) -> list[str]:
    """The groups whose pod, beside the node's DaemonSets, does not fit the node shape it selects."""
    found = []
    for name, group in groups(manifest).items():
        pod = group["template"]["spec"]
        kind = pod.get("nodeSelector", {}).get("node.kubernetes.io/instance-type")
        if kind not in SHAPES["shapes"]:
            found.append(f"{name}: selects no shape of k8s/node-shapes.yaml ({kind})")
            continue
        cpu, memory = allocatable(SHAPES["shapes"][kind])
        requests = [c["resources"]["requests"] for c in pod["containers"]]
        want_cpu = sum(quantity(r["cpu"]) for r in requests) + SHAPES["daemonsets"]["cpu"]
        want_memory = sum(quantity(r["memory"]) for r in requests) + SHAPES["daemonsets"]["memory_gib"]
        if want_cpu > cpu or want_memory > memory:
            found.append(f"{name}: {want_cpu:g} CPU, {want_memory:.1f} GiB on a {kind} giving {cpu:.2f}, {memory:.1f}")
        gpus = sum(int(r.get("nvidia.com/gpu", 0)) for r in requests)
        if gpus > SHAPES["shapes"][kind].get("gpus", 0):
            found.append(f"{name}: {gpus} GPU on a {kind}")
    return found


def test_every_pod_fits_the_node_shape_it_selects(manifest) -> None:
    assert misfits(manifest) == []
    # The arithmetic on one shape: 16 vCPUs keep 0.11 for the kubelet; 32 GiB x 0.95 less 2,829 MiB
    # (255 + 11 x 234 pods) and the 100 MiB eviction threshold leave 27.5 GiB.
    cpu, memory = allocatable(SHAPES["shapes"]["c7i.4xlarge"])
    assert cpu == pytest.approx(15.89) and memory == pytest.approx(27.54, abs=0.01)


def test_a_pod_asking_for_the_whole_node_does_not_fit(manifest) -> None:
    # What a node's nominal size suggests, 16 CPUs and 32 GiB on a c7i.4xlarge, no node can give.
    whole = copy.deepcopy(manifest)
    (worker,) = groups(whole)["cpu"]["template"]["spec"]["containers"]
    worker["resources"] = {"requests": {"cpu": "16", "memory": "32Gi"}, "limits": {"cpu": "16", "memory": "32Gi"}}
    assert [m.split(":")[0] for m in misfits(whole)] == ["cpu"]


def test_the_workers_are_autoscaled_from_zero(manifest) -> None:
    spec = manifest["spec"]["rayClusterSpec"]
    assert spec["enableInTreeAutoscaling"] is True
    for name, group in groups(manifest).items():
        if name != "head":
            assert group["minReplicas"] == 0 < group["maxReplicas"], name


def test_every_container_names_its_own_image_for_the_rows(manifest) -> None:
    for name, group in groups(manifest).items():
        for container in group["template"]["spec"]["containers"]:
            env = {e["name"]: e.get("value") for e in container.get("env", [])}
            assert env.get("SHAPRL_IMAGE") == container["image"], name


def test_the_readmes_table_is_the_manifests(manifest) -> None:
    # k8s/README.md's table of node shapes and requests says what the manifest asks for.
    readme = (REPO / "k8s" / "README.md").read_text()
    for name, group in groups(manifest).items():
        pod = group["template"]["spec"]
        requests = pod["containers"][0]["resources"]["requests"]
        kind = pod["nodeSelector"]["node.kubernetes.io/instance-type"]
        cells = f"`{kind}`" if name == "head" else f"| `{name}` | `{kind}`"
        row = next((line for line in readme.splitlines() if cells in line), "")
        assert f"{requests['cpu']} CPU, {requests['memory']}" in row, (name, row)
        assert row.rstrip(" |").endswith(f"| {group['rayStartParams']['num-cpus']}"), (name, row)
