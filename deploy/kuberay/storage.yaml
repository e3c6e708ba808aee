# The shared volume every hcsp pod mounts at /shared: checkpoints (content-addressed, written by
# the Coordinator) and MCAP replays (written by each RolloutWorker on its own node), one folder
# per run. ReadWriteMany, because the head and all workers write to it at once: NFS, EFS,
# Filestore, Azure Files, CephFS and the like. tests/deploy checks its spec against the
# PersistentVolumeClaimSpec schema embedded in KubeRay's CRD.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: hcsp-artifacts
spec:
  accessModes: [ReadWriteMany]
  storageClassName: nfs  # EDIT: a ReadWriteMany storage class of your cluster
  resources:
    requests:
      storage: 200Gi  # EDIT: checkpoints are small (a skill 1.4 MB, a high level 0.6 MB); replays dominate
