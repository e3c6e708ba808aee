# The Ray cluster launcher on plain VMs (`ray up deploy/ray/cluster.yaml`), the same cluster as
# deploy/kuberay/raycluster.yaml: the image of deploy/Dockerfile on every machine, the head
# running each run's driver and the API, PostgreSQL for the league, a shared /shared for
# artifacts, Redis for the GCS's fault tolerance. tests/deploy validates it against the
# ray-schema.json that ships with Ray and prepares it as `ray up` does. Copy it and edit what the
# comments mark EDIT; deploy/README.md has the procedure.
#
# Each VM needs Docker, the image, and /shared mounted (NFS or similar, the same on every VM).
# The head also needs /etc/hcsp/env, a Docker env file (KEY=VALUE lines):
#   HCSP_DATABASE_URL=postgresql+psycopg://USER:PASSWORD@HOST:5432/hcsp
#   RAY_REDIS_ADDRESS=REDIS_HOST:6379
#   REDIS_PASSWORD=...
#   HCSP_API_TOKEN=...   (optional: enables the API's write routes)
cluster_name: hcsp

provider:
  type: local
  head_ip: 192.0.2.10  # EDIT: your head VM (these are documentation addresses)
  worker_ips: [192.0.2.11, 192.0.2.12, 192.0.2.13, 192.0.2.14]  # EDIT: your rollout VMs

auth:
  ssh_user: ubuntu  # EDIT
  ssh_private_key: ~/.ssh/id_ed25519  # EDIT

docker:
  image: hcsp:cpu  # EDIT: your registry's copy of deploy/Dockerfile's image
  container_name: hcsp
  pull_before_run: true
  # The launcher runs `docker run ... IMAGE bash`: clear the image's hcsp entry point for it.
  run_options:
    - "--entrypoint=''"
    - --ulimit nofile=65536:65536
    - -v /shared:/shared
  head_run_options:
    - --env-file /etc/hcsp/env
  worker_run_options:
    # Workers wait this long for a restarted head's GCS before giving up (as KubeRay sets it).
    - -e RAY_gcs_rpc_server_reconnect_timeout_s=600

# No rollouts on the head (num-cpus 0); the driver, its Coordinator actor (no CPU) and the API
# run there. With RAY_REDIS_ADDRESS set, the GCS keeps its state in Redis and survives a head
# restart (`ray up deploy/ray/cluster.yaml --restart-only`).
head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536; ray start --head --port=6379 --num-cpus=0 --dashboard-host=0.0.0.0
    --redis-password="$REDIS_PASSWORD" --autoscaling-config=~/ray_bootstrap_config.yaml
  # --artifacts /shared: the API serves replays only from inside it, and runs write under /shared.
  - nohup hcsp api --create --host 0.0.0.0 --port 8000 --artifacts /shared > /tmp/hcsp-api.log 2>&1 &

# One RolloutWorker per CPU ([workers] cpus_per_worker = 1); Ray counts the VM's cores.
worker_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --address=$RAY_HEAD_IP:6379
