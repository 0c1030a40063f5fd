# silodyn study service (silodyn serve) on Kubernetes: a volume for its data, one pod, a
# ClusterIP Service. See deploy/README.md ("Kubernetes").
#
#   docker build -f deploy/Dockerfile -t REGISTRY/silodyn:0.1.0 . && docker push REGISTRY/silodyn:0.1.0
#   (set the image below)
#   kubectl create secret generic silodyn-token --from-file=token=./silodyn-token   # >= 16 characters
#   kubectl apply -f deploy/k8s/service.yaml
#   kubectl rollout status deployment/silodyn
#   kubectl port-forward service/silodyn 8080:8080 &
#   curl http://127.0.0.1:8080/v1/health
#
# The service speaks plain HTTP with a bearer token; expose it beyond the cluster only through
# an Ingress / gateway that terminates TLS.
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: silodyn-data
  labels:
    app.kubernetes.io/name: silodyn
spec:
  # One pod writes this volume (SQLite queue, results, bed cache): ReadWriteOnce is enough and
  # is what block storage offers.
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 20Gi
  # storageClassName: standard
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: silodyn
  labels:
    app.kubernetes.io/name: silodyn
spec:
  # Exactly one replica, and Recreate instead of a rolling update. The queue is one SQLite
  # database in the data directory (/data/silodyn.db) and its workers assume they are the only
  # ones: a second server on the same directory would pick up the same queued studies and run
  # them twice, and SQLite's file locks are not to be trusted on network filesystems. During a
  # RollingUpdate the new pod starts before the old one stops, so for a while there would be two
  # (or the new pod would hang waiting for the ReadWriteOnce volume). Recreate stops the old pod
  # first (SIGTERM: running studies go back to the queue), then the new one resumes them. More
  # throughput: raise --workers / the CPU below, or run large studies as sharded Jobs
  # (study-job.yaml).
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: silodyn
  template:
    metadata:
      labels:
        app.kubernetes.io/name: silodyn
    spec:
      automountServiceAccountToken: false  # the server never talks to the Kubernetes API
      # SIGTERM -> stop accepting, interrupt running studies (they stay queued), exit 0.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001  # the data volume and the token file become readable/writable by the group
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: silodyn
          image: silodyn:0.1.0
          imagePullPolicy: IfNotPresent
          # The image's ENTRYPOINT is `silodyn`. One worker with the CPUs of the limit below:
          # without --threads-per-worker the server would size itself by the node's cores.
          args:
            - serve
            - --data
            - /data
            - --bind
            - 0.0.0.0:8080
            - --token-file
            - /run/secrets/silodyn-token
            - --workers
            - "1"
            - --threads-per-worker
            - "2"
          ports:
            - name: http
              containerPort: 8080
          env:
            - name: SILODYN_CACHE_DIR
              value: /data/beds
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: token
              mountPath: /run/secrets
              readOnly: true
            - name: tmp  # readOnlyRootFilesystem: the only other writable place
              mountPath: /tmp
          # /v1/health needs no token.
          readinessProbe:
            httpGet:
              path: /v1/health
              port: http
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          livenessProbe:
            httpGet:
              path: /v1/health
              port: http
            initialDelaySeconds: 10
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "2"
              memory: 4Gi
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: silodyn-data
        - name: token
          secret:
            secretName: silodyn-token
            items:
              - key: token
                path: silodyn-token
            defaultMode: 0440  # root:10001 (fsGroup), readable by the server's group
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
---
apiVersion: v1
kind: Service
metadata:
  name: silodyn
  labels:
    app.kubernetes.io/name: silodyn
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: silodyn
  ports:
    - name: http
      port: 8080
      targetPort: http
