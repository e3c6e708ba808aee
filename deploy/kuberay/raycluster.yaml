# A standing Ray cluster for hcsp leagues on KubeRay (ray.io/v1; checked against the CRD schema of
# KubeRay v1.7.0 vendored in deploy/kuberay/schema/ by tests/deploy). Copy it and edit what the
# comments mark EDIT. deploy/README.md says how to launch it, submit runs and size it.
#
# It needs, in its namespace:
#   Secret hcsp-db         key url: postgresql+psycopg://USER:PASSWORD@HOST:5432/hcsp (the league)
#   Secret hcsp-redis      key password: the Redis that keeps the GCS's state (fault tolerance)
#   Secret hcsp-api        key token: HCSP_API_TOKEN, which enables the API's write routes (optional)
#   PVC    hcsp-artifacts  ReadWriteMany storage for checkpoints and replays (deploy/kuberay/storage.yaml)
#
# Every pod mounts the PVC at /shared: the Coordinator writes checkpoints and each RolloutWorker
# writes the MCAP replays of the episodes it plays where it runs, so runs keep their artifacts
# under /shared (`hcsp league run CONFIG --artifacts /shared/runs/NAME`).
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: hcsp
  labels:
    app.kubernetes.io/name: hcsp
spec:
  rayVersion: "2.61.0"  # EDIT: the Ray the image installed: docker run --entrypoint ray IMAGE --version
  # GCS fault tolerance: the GCS keeps cluster state in Redis, so a restarted head pod finds its
  # workers again (they wait up to RAY_gcs_rpc_server_reconnect_timeout_s, KubeRay sets 600 s).
  # The league's own state is in PostgreSQL; a run in progress is resumed by submitting it again.
  gcsFaultToleranceOptions:
    redisAddress: "hcsp-redis:6379"  # EDIT: your Redis (host:port)
    redisPassword:
      valueFrom:
        secretKeyRef: {name: hcsp-redis, key: password}
  headGroupSpec:
    # The head runs the GCS, the dashboard and job server, each run's driver (`hcsp league run`,
    # whose Coordinator actor takes no CPU) and the API beside it; no rollouts (num-cpus 0).
    rayStartParams:
      num-cpus: "0"
      dashboard-host: "0.0.0.0"
    # KubeRay's head Service (hcsp-head-svc) gets the Ray ports; the API's port is added here.
    headService:
      spec:
        ports:
          - {name: api, port: 8000, targetPort: 8000}
    template:
      spec:
        securityContext: {runAsNonRoot: true, runAsUser: 1000, runAsGroup: 1000, fsGroup: 1000}
        containers:
          - name: ray-head
            image: hcsp:cpu  # EDIT: your registry's copy of deploy/Dockerfile's image
            env:
              # `hcsp league run` reads the database URL from here when --db is not given, so
              # the password stays out of the job's entrypoint (which the dashboard shows).
              - name: HCSP_DATABASE_URL
                valueFrom: {secretKeyRef: {name: hcsp-db, key: url}}
            ports:
              - {name: gcs, containerPort: 6379}
              - {name: dashboard, containerPort: 8265}
              - {name: client, containerPort: 10001}
            # Measured on a 2-core machine during a league run: the Coordinator actor 0.4 GB RSS,
            # the GCS, raylet and agents 0.5 GB together. 8Gi is headroom over that 0.9 GB, not a
            # measurement: room for the drivers, a Learner (no CPU of its own) that Ray may place
            # here, and the object store.
            resources:
              requests: {cpu: "2", memory: 8Gi}
              limits: {cpu: "2", memory: 8Gi}
            volumeMounts:
              - {name: shared, mountPath: /shared}
          - name: api
            image: hcsp:cpu  # EDIT: as above
            # The image's entry point is hcsp. --artifacts /shared: replays are served only from
            # inside the folders named here (default /app/runs), and runs write theirs under /shared.
            args: ["api", "--create", "--host", "0.0.0.0", "--port", "8000", "--artifacts", "/shared"]
            env:
              - name: HCSP_DATABASE_URL
                valueFrom: {secretKeyRef: {name: hcsp-db, key: url}}
              - name: HCSP_API_TOKEN
                valueFrom: {secretKeyRef: {name: hcsp-api, key: token, optional: true}}
            ports:
              - {name: api, containerPort: 8000}
            readinessProbe:
              httpGet: {path: /health, port: 8000}
              periodSeconds: 10
            resources:  # not measured: a guess for one uvicorn process
              requests: {cpu: 500m, memory: 1Gi}
              limits: {cpu: "1", memory: 1Gi}
            volumeMounts:
              - {name: shared, mountPath: /shared, readOnly: true}  # replays, served by /replays
        volumes:
          - name: shared
            persistentVolumeClaim: {claimName: hcsp-artifacts}
  workerGroupSpecs:
    # Rollouts: RolloutWorkers, [workers] cpus_per_worker CPUs each. A pod of 8 CPUs holds 8
    # one-thread workers; deploy/README.md sizes the group from `hcsp bench rollout`.
    - groupName: rollout
      replicas: 4  # EDIT: pods; 4 x 8 = 32 CPUs fit a run with rollout_workers = 32
      minReplicas: 1
      maxReplicas: 16
      rayStartParams:
        num-cpus: "8"
      template:
        spec:
          securityContext: {runAsNonRoot: true, runAsUser: 1000, runAsGroup: 1000, fsGroup: 1000}
          containers:
            - name: ray-worker
              image: hcsp:cpu  # EDIT: as above
              # A RolloutWorker measured 0.33-0.47 GB RSS (its games, torch, the policies sent to
              # it); 8 of them and Ray's processes take 3.1-4.3 GB. 16Gi is headroom over that,
              # not a measurement: the object store (Ray gives it 30% of the memory) and room for
              # larger game batches.
              resources:
                requests: {cpu: "8", memory: 16Gi}
                limits: {cpu: "8", memory: 16Gi}
              volumeMounts:
                - {name: shared, mountPath: /shared}
          volumes:
            - name: shared
              persistentVolumeClaim: {claimName: hcsp-artifacts}
    # GPU nodes for learners, off (0 pods): today's Learner actor asks Ray for no GPU and runs its
    # update on CPU, so nothing is scheduled here until a learner requests `num_gpus`.
    - groupName: learner-gpu
      replicas: 0
      minReplicas: 0
      maxReplicas: 2
      rayStartParams:
        num-cpus: "8"
        num-gpus: "1"
      template:
        spec:
          securityContext: {runAsNonRoot: true, runAsUser: 1000, runAsGroup: 1000, fsGroup: 1000}
          containers:
            - name: ray-worker
              image: hcsp:cuda  # EDIT: deploy/Dockerfile built with --build-arg TORCH=cuda
              # Not measured (no GPU learner runs yet): 32Gi is a placeholder.
              resources:
                requests: {cpu: "8", memory: 32Gi, nvidia.com/gpu: "1"}
                limits: {cpu: "8", memory: 32Gi, nvidia.com/gpu: "1"}
              volumeMounts:
                - {name: shared, mountPath: /shared}
          volumes:
            - name: shared
              persistentVolumeClaim: {claimName: hcsp-artifacts}
