# One league run as a KubeRay RayJob (ray.io/v1; checked against KubeRay v1.7.0's CRD schema in
# deploy/kuberay/schema/ by tests/deploy), submitted to the standing cluster of raycluster.yaml.
# Copy it per run and edit what the comments mark EDIT; deploy/README.md has the whole procedure.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: hcsp-stage2  # EDIT: one RayJob per run
spec:
  # The cluster of deploy/kuberay/raycluster.yaml (KubeRay labels its pods ray.io/cluster=NAME).
  clusterSelector:
    ray.io/cluster: hcsp
  # The driver runs on the head pod, where HCSP_DATABASE_URL (the hcsp-db Secret) names the
  # league database; without --db, `hcsp league run` reads it there. The config is one of the
  # image's presets (absolute: the driver's working directory is Ray's, not /app); a config of
  # your own goes into presets/ before the image is built, or through `ray job submit
  # --working-dir .` (deploy/README.md). Artifacts go to the shared volume, one folder per run.
  entrypoint: hcsp league run /app/presets/stage2.toml --artifacts /shared/runs/stage2  # EDIT: config and folder
  submissionMode: K8sJobMode
