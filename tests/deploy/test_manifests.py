"""Every deployment manifest parses and validates: KubeRay's RayCluster and RayJob against the
CRDs' vendored OpenAPI schema, closed to unknown fields (deploy/kuberay/schema/README.md), the
volume claim against the PersistentVolumeClaimSpec that schema embeds, the Ray cluster launcher
config against the ray-schema.json installed with Ray; and the hcsp commands in them are ones
the CLI accepts, with configs that load."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import jsonschema
import pytest
import ray.autoscaler

from league.cli import build_parser
from league.running.config import load_config
from tests.deploy.manifests import (
    LAUNCHER,
    MANIFESTS,
    ROOT,
    SCHEMAS,
    closed,
    crd_schema,
    documents,
    hcsp_argv,
    load_documents,
    pod_templates,
    readme_commands,
)

IMAGE_ROOT = Path("/app")  # deploy/Dockerfile's WORKDIR, where it copies presets/
KNOWN_KINDS = {"RayCluster", "RayJob", "PersistentVolumeClaim"}


def validate(instance: dict, schema: dict) -> None:
    jsonschema.Draft7Validator(schema).validate(instance)


def test_every_manifest_parses_into_kinds_this_test_validates():
    kinds = [doc["kind"] for path in MANIFESTS for doc in load_documents(path)]
    assert set(kinds) <= KNOWN_KINDS, f"a manifest kind no test validates: {set(kinds) - KNOWN_KINDS}"
    assert sorted(kinds) == ["PersistentVolumeClaim", "RayCluster", "RayJob"]


def test_vendored_schemas_name_their_source_release():
    for kind, path in SCHEMAS.items():
        comment = json.loads(path.read_text())["$comment"]
        assert f"ray.io/v1 {kind}," in comment and "ray-project/kuberay v1.7.0" in comment


@pytest.mark.parametrize("kind", ["RayCluster", "RayJob"])
def test_kuberay_manifests_validate_against_the_closed_crd_schema(kind):
    [doc] = documents(kind)
    assert doc["apiVersion"] == "ray.io/v1"
    validate(doc, crd_schema(kind))


@pytest.mark.parametrize(("kind", "where", "field"), [
    ("RayCluster", ("spec", "headGroupSpec"), "rayStartParam"),  # a misspelt field of KubeRay's own
    ("RayCluster", ("spec", "headGroupSpec", "template", "spec", "containers", 0), "resource"),  # of a container
    ("RayCluster", ("spec", "gcsFaultToleranceOptions"), "redisAdress"),
    ("RayJob", ("spec",), "entrypiont"),
    ("RayJob", ("spec",), "submissionMod"),
])
def test_an_unknown_field_fails_validation(kind, where, field):
    doc = copy.deepcopy(documents(kind)[0])
    node = doc
    for key in where:
        node = node[key]
    node[field] = {}
    with pytest.raises(jsonschema.ValidationError, match=field):
        validate(doc, crd_schema(kind))


def test_closing_keeps_fields_kubernetes_preserves():
    fields = {"a": {"type": "string"}}
    schema = closed({"type": "object", "properties": {
        "kept": {"type": "object", "properties": fields, "x-kubernetes-preserve-unknown-fields": True},
        "strict": {"type": "object", "properties": fields}}})
    validate({"kept": {"a": "x", "other": 1}}, schema)
    with pytest.raises(jsonschema.ValidationError):
        validate({"strict": {"a": "x", "other": 1}}, schema)


def test_the_volume_claim_validates_against_the_crds_persistent_volume_claim_spec():
    [claim] = documents("PersistentVolumeClaim")
    assert claim["apiVersion"] == "v1" and set(claim) == {"apiVersion", "kind", "metadata", "spec"}
    volume = crd_schema("RayCluster")["properties"]["spec"]["properties"]["headGroupSpec"]["properties"]["template"][
        "properties"]["spec"]["properties"]["volumes"]["items"]
    claim_spec = volume["properties"]["ephemeral"]["properties"]["volumeClaimTemplate"]["properties"]["spec"]
    validate(claim["spec"], claim_spec)
    assert "ReadWriteMany" in claim["spec"]["accessModes"]  # the head and every worker write to it


def test_every_pod_mounts_the_claim_and_runs_as_the_images_user():
    [claim] = documents("PersistentVolumeClaim")
    [cluster] = documents("RayCluster")
    templates = pod_templates(cluster)
    assert len(templates) >= 3  # head, rollout workers, GPU learners
    for template in templates:
        spec = template["spec"]
        claims = {v["persistentVolumeClaim"]["claimName"] for v in spec["volumes"] if "persistentVolumeClaim" in v}
        assert claims == {claim["metadata"]["name"]}
        assert spec["securityContext"]["runAsNonRoot"] is True and spec["securityContext"]["runAsUser"] == 1000
        for container in spec["containers"]:
            assert any(m["mountPath"] == "/shared" for m in container["volumeMounts"])
            assert container["resources"]["requests"] == container["resources"]["limits"] or container["name"] == "api"


def test_gcs_fault_tolerance_uses_redis_with_a_password_from_a_secret():
    [cluster] = documents("RayCluster")
    ft = cluster["spec"]["gcsFaultToleranceOptions"]
    assert ft["redisAddress"] and "secretKeyRef" in ft["redisPassword"]["valueFrom"]


def test_the_database_url_comes_from_a_secret_wherever_hcsp_opens_it():
    [cluster] = documents("RayCluster")
    head = cluster["spec"]["headGroupSpec"]["template"]["spec"]["containers"]
    for container in head:
        [url] = [e for e in container["env"] if e["name"] == "HCSP_DATABASE_URL"]
        assert url["valueFrom"]["secretKeyRef"]["key"] == "url"


def test_the_rayjob_targets_the_cluster_and_the_api_is_on_the_head_service():
    [cluster] = documents("RayCluster")
    [job] = documents("RayJob")
    assert job["spec"]["clusterSelector"] == {"ray.io/cluster": cluster["metadata"]["name"]}
    head = cluster["spec"]["headGroupSpec"]
    [api] = [c for c in head["template"]["spec"]["containers"] if c["name"] == "api"]
    api_port = api["ports"][0]["containerPort"]
    assert {p["targetPort"] for p in head["headService"]["spec"]["ports"]} == {api_port}
    args = build_parser().parse_args(api["args"])
    assert args.port == api_port and args.host == "0.0.0.0"


def launcher_config() -> dict:
    [config] = load_documents(LAUNCHER)
    return config


def api_container() -> dict:
    [cluster] = documents("RayCluster")
    [api] = [c for c in cluster["spec"]["headGroupSpec"]["template"]["spec"]["containers"] if c["name"] == "api"]
    return api


def served_roots(argv: list[str]) -> list[Path]:
    """The folders an `hcsp api` command serves replays from (none named: its relative default)."""
    args = build_parser().parse_args(argv)
    assert args.func.__name__ == "run_serve"
    return [Path(root) for root in args.artifacts or []]


def run_folders() -> list[Path]:
    """The artifact folders of the runs the deployment starts: the RayJob's entrypoint and each
    `hcsp league run` in deploy/README.md."""
    [job] = documents("RayJob")
    commands = [hcsp_argv(job["spec"]["entrypoint"])] + readme_commands()
    runs = [build_parser().parse_args(argv) for argv in commands if argv[:2] == ["league", "run"]]
    return [Path(args.artifacts) for args in runs if args.artifacts]


def launcher_mounts(config: dict) -> list[Path]:
    """The container paths of the launcher's `docker run -v HOST:CONTAINER` options."""
    options = [word for option in config["docker"]["run_options"] for word in option.split()]
    return [Path(options[i + 1].split(":")[1]) for i, word in enumerate(options[:-1]) if word == "-v"]


def test_the_api_serves_the_folder_the_runs_write_to():
    folders = run_folders()
    assert len(folders) >= 2 and all(folder.is_absolute() for folder in folders)  # the RayJob's, the README's
    api = api_container()
    launcher = launcher_config()
    [vm_api] = [argv for argv in map(hcsp_argv, launcher["head_start_ray_commands"]) if argv]
    for where, argv, mounts in (
        ("kuberay/raycluster.yaml", api["args"], [Path(m["mountPath"]) for m in api["volumeMounts"]]),
        ("ray/cluster.yaml", vm_api, launcher_mounts(launcher)),
    ):
        roots = served_roots(argv)
        assert roots, f"{where}: hcsp api names no --artifacts, so it serves only its own runs folder"
        # the API starts before any league run has made the database
        assert build_parser().parse_args(argv).create, f"{where}: hcsp api without --create refuses a new database"
        for root in roots:
            assert any(root.is_relative_to(mount) for mount in mounts), f"{where}: {root} is not on a mount"
        for folder in folders:
            assert any(folder.is_relative_to(root) for root in roots), f"{where}: the API does not serve {folder}"


def image_path(argument: str) -> Path:
    """A path inside the image, as the file in this checkout that the Dockerfile copied there."""
    path = Path(argument)
    return ROOT / path.relative_to(IMAGE_ROOT) if path.is_absolute() else ROOT / path


def test_the_rayjob_entrypoint_is_a_league_run_the_cli_accepts_with_a_config_that_loads():
    [job] = documents("RayJob")
    argv = hcsp_argv(job["spec"]["entrypoint"])
    assert argv[:2] == ["league", "run"]
    args = build_parser().parse_args(argv)
    assert args.db is None  # the head's HCSP_DATABASE_URL, from the Secret
    assert args.artifacts.startswith("/shared/")
    load_config(image_path(args.config))


def test_the_cluster_launcher_config_validates_against_rays_schema():
    schema = json.loads((Path(ray.autoscaler.__file__).parent / "ray-schema.json").read_text())
    jsonschema.validate(launcher_config(), schema)


def test_the_cluster_launcher_config_prepares_as_ray_up_does():
    from ray.autoscaler._private.util import prepare_config, validate_config

    prepared = prepare_config(launcher_config())
    validate_config(prepared)
    assert prepared["max_workers"] == len(prepared["provider"]["worker_ips"])


def test_the_cluster_launcher_runs_the_images_ray_and_an_api_the_cli_accepts():
    config = launcher_config()
    assert "--entrypoint=''" in config["docker"]["run_options"]  # the launcher's `docker run IMAGE bash`
    commands = [hcsp_argv(c) for c in config["head_start_ray_commands"]]
    [api] = [argv for argv in commands if argv]
    assert build_parser().parse_args(api).func.__name__ == "run_serve"


def test_names_and_replicas_pass_the_operators_own_checks():
    # Two of KubeRay's Go-side validations that no schema states (ray-operator's validation.go):
    # names are DNS-1035 labels, and without autoscaling each group sets min <= replicas <= max.
    dns1035 = re.compile(r"[a-z]([-a-z0-9]{0,61}[a-z0-9])?")
    for kind in ("RayCluster", "RayJob"):
        [doc] = documents(kind)
        assert dns1035.fullmatch(doc["metadata"]["name"]), doc["metadata"]["name"]
    [cluster] = documents("RayCluster")
    assert not cluster["spec"].get("enableInTreeAutoscaling")
    for group in cluster["spec"]["workerGroupSpecs"]:
        assert group["minReplicas"] <= group["replicas"] <= group["maxReplicas"], group["groupName"]
