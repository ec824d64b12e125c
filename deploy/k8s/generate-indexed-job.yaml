# One shard of a seed range per completion index (docs/scaling.md). Kubernetes sets JOB_COMPLETION_INDEX
# (0 .. completions-1) in every pod of an Indexed Job; the shard count in --shard must equal `completions`.
#
#   kubectl apply -f deploy/k8s/generate-indexed-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/modi-generate
#   kubectl apply -f deploy/k8s/merge-job.yaml
#
# Every pod writes parts/gen.<first>-<end>.npy (+ .w.npy, .seeds.json) on the shared volume: no collisions, and a
# retried pod rewrites its own files all or nothing. crates/modi-cli/tests/cli_shard.rs runs this command for every
# index locally and checks the merge.
apiVersion: batch/v1
kind: Job
metadata:
  name: modi-generate
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimit: 8
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: modi
          image: registry.example.com/modi:latest   # any image with the `modi` binary on PATH
          workingDir: /data
          command: ["sh", "-c"]
          args:
            - mkdir -p parts && modi generate --seeds 0..1000000 --shard "$JOB_COMPLETION_INDEX/8" --backend cpu --out parts/gen.npy
          resources:
            requests: {cpu: "8", memory: 1Gi}
            limits: {memory: 2Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: modi-data   # ReadWriteMany, shared by every pod and the merge job
