# Merge the shards of deploy/k8s/generate-indexed-job.yaml after that Job completed (docs/scaling.md).
apiVersion: batch/v1
kind: Job
metadata:
  name: modi-merge
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: modi
          image: registry.example.com/modi:latest
          workingDir: /data
          command: ["sh", "-c"]
          args:
            - mkdir -p merged && modi merge --out merged/gen.npy parts/
          resources:
            requests: {cpu: "1", memory: 256Mi}
            limits: {memory: 512Mi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: modi-data
