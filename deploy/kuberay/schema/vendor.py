"""Write the ray.io/v1 openAPIV3Schema of a KubeRay CRD as JSON, unchanged, with its source in a
``$comment``. How the schemas beside this file were made (see README.md there):

    python deploy/kuberay/schema/vendor.py CRD.yaml "SOURCE" > deploy/kuberay/schema/KIND.json
"""

from __future__ import annotations

import json
import sys

import yaml

VERSION = "v1"


def schema_of(crd: dict, source: str) -> dict:
    [served] = [v for v in crd["spec"]["versions"] if v["name"] == VERSION]
    kind = crd["spec"]["names"]["kind"]
    comment = f"openAPIV3Schema of {crd['spec']['group']}/{VERSION} {kind}, unchanged, from {source}"
    return {"$comment": comment, **served["schema"]["openAPIV3Schema"]}


if __name__ == "__main__":
    crd_path, source = sys.argv[1:]
    with open(crd_path) as f:
        crd = yaml.safe_load(f)
    json.dump(schema_of(crd, source), sys.stdout, indent=1, sort_keys=True)
    sys.stdout.write("\n")
