# The example batch (graphs/batch/quality.ron) as a Kubernetes Indexed Job: one pod per case, the case chosen by
# the pod's completion index (JOB_COMPLETION_INDEX, which `t4d-graph batch MANIFEST --index` reads), the outputs
# and the content-addressed cache on one ReadWriteMany volume that every pod sees. A final Job collects the
# summary once this one has finished:
#   kubectl apply -f deploy/k8s-indexed-job.yaml
#   kubectl wait --for=condition=complete --timeout=2h job/t4d-batch-quality   # or condition=failed
#   kubectl create job t4d-batch-quality-collect --image=IMAGE -- \
#     t4d-graph batch /work/graphs/batch/quality.ron --collect --out /data/out
# Not run by this project's CI (no Kubernetes cluster here); `kubectl apply --dry-run=client` checks the syntax.
#
# Exit codes of `t4d-graph batch --index` (README, "Datasets and clusters"): 0 ok; 1 a case failed on bad input and
# 2 the manifest is invalid (permanent: the pod failure policy fails the index at once, no retry); 75 transient
# (I/O, cancelled) and signals (killed, evicted): retried up to backoffLimitPerIndex times; a finished case's
# nodes come from the shared cache on the retry.
apiVersion: batch/v1
kind: Job
metadata:
  name: t4d-batch-quality
spec:
  completionMode: Indexed
  completions: 8            # the number of cases in the manifest
  parallelism: 4            # at most this many pods at once
  backoffLimitPerIndex: 2   # retries per case (Kubernetes >= 1.29)
  maxFailedIndexes: 8       # one case's failure never stops the others
  podFailurePolicy:
    rules:
      - action: FailIndex          # bad input or manifest: retrying cannot help
        onExitCodes:
          containerName: t4d
          operator: In
          values: [1, 2]
      - action: Ignore             # the node went away (eviction, preemption): retry without counting it
        onPodConditions:
          - type: DisruptionTarget
      # 75 (transient) and 128+signal count against backoffLimitPerIndex, i.e. are retried.
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: t4d
          image: ghcr.io/example/t4d:latest   # an image with t4d-graph on PATH and the checkout at /work
          workingDir: /work
          command: ["t4d-graph", "batch", "graphs/batch/quality.ron", "--index",
                    "--out", "/data/out", "--cache-dir", "/data/t4d-cache", "--resume"]
          env:
            - name: RAYON_NUM_THREADS
              value: "2"
          resources:
            requests: { cpu: "2", memory: 2Gi }
            limits: { cpu: "2", memory: 4Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
            - { name: shared, mountPath: /shared, readOnly: true }   # ../shared/data for the manifest's models
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: t4d-batch-data }     # ReadWriteMany (NFS, CephFS, EFS, …)
        - name: shared
          persistentVolumeClaim: { claimName: t4d-shared-data, readOnly: true }
