# One study fanned out over N pods (a Kubernetes Indexed Job), then merged into one results
# file by a second Job. Each pod runs deploy/cluster/run-shard.sh, i.e.
#   silodyn run study.json --shard I/N -o /results/<name>/shards/study.shard-I-of-N.h5
# with I = JOB_COMPLETION_INDEX + 1; the merge Job runs deploy/cluster/merge-shards.sh, i.e.
# `silodyn merge` of the N files. The merged file equals what one `silodyn run study.json` gives.
#
# Order (the two Jobs are told apart by the label app.kubernetes.io/component):
#   kubectl create configmap silodyn-study --from-file=study.json=studies/quick_braking.json
#   kubectl apply -f deploy/k8s/study-job.yaml -l app.kubernetes.io/component=shards
#   kubectl wait --for=condition=complete --timeout=24h job/silodyn-study-shards
#   kubectl apply -f deploy/k8s/study-job.yaml -l app.kubernetes.io/component=merge
#   kubectl wait --for=condition=complete --timeout=1h job/silodyn-study-merge
#   kubectl logs job/silodyn-study-merge       # the summary table
# (`kubectl wait` only returns early on success: if the shard Job fails, it runs into its
# timeout; `kubectl get job silodyn-study-shards` and `kubectl logs job/...` say why.)
# The results stay on the silodyn-results volume: /results/<STUDY_NAME>/<STUDY_NAME>.h5.
#
# Another study or shard count: the ConfigMap, STUDY_NAME, and N in four places (completions,
# parallelism, and SHARD_COUNT in each of the two Jobs). Before rerunning with the same names, delete the
# old Jobs (kubectl delete job silodyn-study-shards silodyn-study-merge): a Job's pod template
# cannot be changed.
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: silodyn-results
  labels:
    app.kubernetes.io/name: silodyn
    app.kubernetes.io/component: shards
spec:
  # Every shard pod writes here, on whatever node it lands, and the merge pod reads all of it:
  # ReadWriteMany (NFS, CephFS, a cloud file service; block storage classes cannot do this).
  # Each pod writes only its own file, atomically (a temporary file renamed into place).
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 20Gi
  # storageClassName: nfs
---
apiVersion: batch/v1
kind: Job
metadata:
  name: silodyn-study-shards
  labels:
    app.kubernetes.io/name: silodyn
    app.kubernetes.io/component: shards
spec:
  completionMode: Indexed  # each pod gets JOB_COMPLETION_INDEX = 0..completions-1
  completions: 4           # = SHARD_COUNT below
  parallelism: 4
  backoffLimit: 6
  podFailurePolicy:
    rules:
      # Exit 2: invalid study, index or count. Retrying cannot help: fail the Job at once.
      - action: FailJob
        onExitCodes:
          containerName: shard
          operator: In
          values: [2]
      # A pod evicted or preempted is rerun without counting against backoffLimit.
      - action: Ignore
        onPodConditions:
          - type: DisruptionTarget
            status: "True"
  template:
    metadata:
      labels:
        app.kubernetes.io/name: silodyn
        app.kubernetes.io/component: shards
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: shard
          image: silodyn:0.1.0
          imagePullPolicy: IfNotPresent
          # Exit 0: the shard file is written (cases that failed are in it with their message);
          # 1: interrupted or no file (the pod is retried); 2: invalid input.
          command: ["/usr/share/silodyn/cluster/run-shard.sh"]
          args: ["/study/study.json", "/results/$(STUDY_NAME)/shards"]
          env:
            - name: STUDY_NAME
              value: quick-braking
            - name: SHARD_COUNT
              value: "4"  # = completions
            # Threads = the CPU limit (rounded up): TBB would otherwise use every core of the node.
            - name: SILODYN_THREADS
              valueFrom:
                resourceFieldRef:
                  containerName: shard
                  resource: limits.cpu
                  divisor: "1"
            # Settled beds: a per-pod cache. Pods of one study settle the same beds at the same
            # time, and the cache's temporary file names (pid-based) could collide between
            # containers on one shared volume.
            - name: SILODYN_CACHE_DIR
              value: /cache
            # HDF5's file locks fail on some network filesystems; every file here has one writer
            # (written to a temporary name, then renamed).
            - name: HDF5_USE_FILE_LOCKING
              value: "FALSE"
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: study
              mountPath: /study
              readOnly: true
            - name: results
              mountPath: /results
            - name: cache
              mountPath: /cache
            - name: tmp
              mountPath: /tmp
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "2"
              memory: 4Gi
      volumes:
        - name: study
          configMap:
            name: silodyn-study
        - name: results
          persistentVolumeClaim:
            claimName: silodyn-results
        - name: cache
          emptyDir:
            sizeLimit: 2Gi
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: silodyn-study-merge
  labels:
    app.kubernetes.io/name: silodyn
    app.kubernetes.io/component: merge
spec:
  completions: 1
  backoffLimit: 2
  podFailurePolicy:
    rules:
      # Exit 1: merged, but some case failed or was cancelled (the file is written and says
      # which; the same exit code a single `silodyn run` gives). Exit 2: shards missing or not
      # the shards of one study. Neither changes on a retry.
      - action: FailJob
        onExitCodes:
          containerName: merge
          operator: In
          values: [1, 2]
  template:
    metadata:
      labels:
        app.kubernetes.io/name: silodyn
        app.kubernetes.io/component: merge
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: merge
          image: silodyn:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["/usr/share/silodyn/cluster/merge-shards.sh"]
          args: ["/results/$(STUDY_NAME)/shards", "$(SHARD_COUNT)", "/results/$(STUDY_NAME)/$(STUDY_NAME).h5"]
          env:
            - name: STUDY_NAME
              value: quick-braking
            - name: SHARD_COUNT
              value: "4"  # = completions of silodyn-study-shards
            - name: HDF5_USE_FILE_LOCKING
              value: "FALSE"
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: results
              mountPath: /results
            - name: tmp
              mountPath: /tmp
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              cpu: "1"
              memory: 4Gi
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: silodyn-results
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
