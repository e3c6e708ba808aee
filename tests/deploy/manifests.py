"""The deployment files and the schemas they are checked against, for the tests beside this file.

Kubernetes keeps only the fields a CRD's structural schema declares: an unknown (misspelt) field
is dropped without a word unless the schema says ``x-kubernetes-preserve-unknown-fields``. To
catch such a field here, every object schema that declares its properties is closed
(``additionalProperties: false``), as ``kubectl apply --validate=strict`` would refuse it.
"""

from __future__ import annotations

import copy
import json
import re
import shlex
from functools import cache
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
KUBERAY = DEPLOY / "kuberay"
SCHEMAS = {"RayCluster": KUBERAY / "schema" / "raycluster.json", "RayJob": KUBERAY / "schema" / "rayjob.json"}
MANIFESTS = sorted(KUBERAY.glob("*.yaml"))
LAUNCHER = DEPLOY / "ray" / "cluster.yaml"
README = DEPLOY / "README.md"
FENCE = re.compile(r"^```[a-z]*\n(.*?)^```", re.M | re.S)
BRANCHES = ("anyOf", "oneOf", "allOf", "not")  # alternatives: closing one would refuse the others' fields


def closed(schema: dict[str, Any]) -> dict[str, Any]:
    """``schema`` with every object that lists its properties closed to others, except where
    Kubernetes keeps unknown fields; ``nullable`` spelled as JSON Schema spells it."""
    schema = copy.deepcopy(schema)

    def close(node: Any) -> None:
        if isinstance(node, list):
            for item in node:
                close(item)
            return
        if not isinstance(node, dict):
            return
        if node.get("nullable") and isinstance(node.get("type"), str):
            node["type"] = [node["type"], "null"]
        if ("properties" in node and "additionalProperties" not in node
                and not node.get("x-kubernetes-preserve-unknown-fields")):
            node["additionalProperties"] = False
        for key, value in node.items():
            if key not in BRANCHES:
                close(value)

    close(schema)
    return schema


@cache
def crd_schema(kind: str) -> dict[str, Any]:
    return closed(json.loads(SCHEMAS[kind].read_text()))


def load_documents(path: Path) -> list[dict[str, Any]]:
    return [doc for doc in yaml.safe_load_all(path.read_text()) if doc is not None]


def documents(kind: str) -> list[dict[str, Any]]:
    return [doc for path in MANIFESTS for doc in load_documents(path) if doc.get("kind") == kind]


def pod_templates(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """The pod templates of a RayCluster (or a RayJob's own rayClusterSpec)."""
    spec = doc["spec"].get("rayClusterSpec", doc["spec"]) if doc["kind"] == "RayJob" else doc["spec"]
    if "headGroupSpec" not in spec:
        return []
    return [spec["headGroupSpec"]["template"]] + [group["template"] for group in spec.get("workerGroupSpecs", [])]


def hcsp_argv(command: str) -> list[str] | None:
    """The arguments after ``hcsp`` in one shell command line (``... -- hcsp ARGS`` too), or
    ``None`` when the line runs no hcsp."""
    words = shlex.split(command, comments=True)
    for i, word in enumerate(words):
        if word == "hcsp" and (i == 0 or words[i - 1] in ("--", "&&", ";", "nohup", "|")):
            rest = words[i + 1:]
            for end, w in enumerate(rest):
                if w in ("&&", ";", "|", "&", ">", "2>&1") or w.startswith((">", "2>")):
                    return rest[:end]
            return rest
    return None


def readme_commands() -> list[list[str]]:
    """The hcsp arguments of each command line in the README's fenced blocks (continued lines joined)."""
    commands = []
    for block in FENCE.findall(README.read_text()):
        for line in block.replace("\\\n", " ").splitlines():
            argv = hcsp_argv(line)
            if argv is not None:
                commands.append(argv)
    return commands
