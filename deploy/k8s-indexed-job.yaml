# Sharded ingest as a Kubernetes Indexed Job: one pod per shard, then one merge Job.
#
#   kubectl apply -f deploy/k8s-indexed-job.yaml
#   kubectl wait --for=condition=complete job/grifdata-ingest --timeout=24h
#   kubectl apply -f - <<< "$(sed -n '/^# --- merge ---/,$p' deploy/k8s-indexed-job.yaml)"
#
# Needs: a ReadWriteMany volume (claim `grifdata-data`) holding the sources under /data/raw
# and receiving the shards and the dataset, and an image with grifdata on PATH.
# Each pod reads JOB_COMPLETION_INDEX; GRIFDATA_SHARD_COUNT must equal `completions`.
# A failed index is retried by the Job (backoffLimitPerIndex); a rerun of one index redoes
# only its shard. Run the merge only when every index succeeded.
apiVersion: batch/v1
kind: Job
metadata:
  name: grifdata-ingest
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: ingest
          image: ghcr.io/your-lab/grifdata:latest   # edit: an image with grifdata
          env:
            - name: GRIFDATA_SHARD_COUNT
              value: "16"                          # must equal completions
          command: ["/bin/sh", "-c"]
          args:
            - >-
              grifdata ingest /data/raw
              --out /data/shards/shard-$(printf %05d "$JOB_COMPLETION_INDEX")
              --shard auto --jobs 8 --image-size 128 || [ $? -eq 3 ]
          resources:
            requests: {cpu: "8", memory: 8Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: grifdata-data}
# --- merge ---
---
apiVersion: batch/v1
kind: Job
metadata:
  name: grifdata-merge
spec:
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: ghcr.io/your-lab/grifdata:latest
          command: ["/bin/sh", "-c"]
          args: ["grifdata merge /data/shards/shard-* --out /data/dataset"]
          resources:
            requests: {cpu: "8", memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: grifdata-data}
