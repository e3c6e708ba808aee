# KubeRay RayJob: runs a league on a RayCluster built from deploy/Dockerfile.
# The league database must be reachable from the head pod (PostgreSQL on a cluster),
# and the artifact directory must be storage every pod shares (checkpoints and replays).
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: hcsp-league
spec:
  entrypoint: hcsp league run presets/smoke.toml --address auto --db $(HCSP_DATABASE_URL) --artifacts /shared/artifacts
  shutdownAfterJobFinishes: true
  rayClusterSpec:
    headGroupSpec:
      rayStartParams: {dashboard-host: "0.0.0.0", num-cpus: "0"}
      template:
        spec:
          containers:
            - name: ray-head
              image: hcsp:latest
              env:
                - {name: HCSP_DATABASE_URL, valueFrom: {secretKeyRef: {name: hcsp-db, key: url}}}
              volumeMounts: [{name: shared, mountPath: /shared}]
          volumes: [{name: shared, persistentVolumeClaim: {claimName: hcsp-shared}}]
    workerGroupSpecs:
      - groupName: rollout
        replicas: 2
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: hcsp:latest
                resources: {requests: {cpu: "4"}, limits: {cpu: "4"}}
                volumeMounts: [{name: shared, mountPath: /shared}]
            volumes: [{name: shared, persistentVolumeClaim: {claimName: hcsp-shared}}]
