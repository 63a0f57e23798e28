# Replay shards. Each pod is one independent `stride replay`: its own tables,
# its own MCAP segments on its own volume (data-replay-<i>), its own iceoryx2
# shared memory for the actors in the pod. The overlay sets the number of shards
# (replicas) and adds the co-located actors.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
  labels:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: replay
spec:
  serviceName: replay
  replicas: 1
  # Shards do not depend on each other: start and replace them all at once.
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: stride
      app.kubernetes.io/component: replay
  template:
    metadata:
      labels:
        app.kubernetes.io/name: stride
        app.kubernetes.io/component: replay
      annotations:
        # `kubectl logs replay-0` without -c: the replay, not a co-located actor.
        kubectl.kubernetes.io/default-container: replay
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM: the replay stops its streams, gives connections 2 s, drains
      # iceoryx2 once more and closes its MCAP segment.
      terminationGracePeriodSeconds: 30
      # One uid for every container of the pod: iceoryx2 creates its shared
      # memory and files owner-only, so co-located actors must run as the same
      # user as the replay. fsGroup makes the volumes and secrets readable/writable.
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: replay
          image: stride:latest
          args:
            - replay
            - --listen
            - 0.0.0.0:50051
            - --record-dir
            - /data/mcap
            # After a crash or a rescheduling: read the segments back, then record on.
            - --resume
            - --service-prefix
            - stride/shard
            - --metrics-listen
            - 0.0.0.0:9464
            # Plaintext grpc.health.v1 only, for the kubelet's probes; no data.
            - --health-listen
            - 0.0.0.0:50060
            - --token-file
            - /etc/stride/token/token
            - --tls-cert
            - /etc/stride/tls/tls.crt
            - --tls-key
            - /etc/stride/tls/tls.key
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9464
            - name: health
              containerPort: 50060
          # The kubelet's gRPC probe speaks neither TLS nor bearer tokens, hence
          # the separate health port. `--resume` reads every recorded segment
          # back before the replay serves: the startup probe allows 30 minutes
          # for that before liveness takes over.
          startupProbe:
            grpc:
              port: 50060
            periodSeconds: 10
            failureThreshold: 180
          readinessProbe:
            grpc:
              port: 50060
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 3
          livenessProbe:
            grpc:
              port: 50060
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              memory: 8Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: [ALL]
          volumeMounts:
            - name: data
              mountPath: /data
            # iceoryx2: shared memory segments (/dev/shm/iox2_*) and its
            # service, node and event files (/tmp/iceoryx2). Every container
            # that talks iceoryx2 with this replay mounts both.
            - name: shm
              mountPath: /dev/shm
            - name: iceoryx2
              mountPath: /tmp/iceoryx2
            - name: tls
              mountPath: /etc/stride/tls
              readOnly: true
            - name: token
              mountPath: /etc/stride/token
              readOnly: true
      volumes:
        # tmpfs; its pages count against the memory of the container that
        # touches them first. A few MiB per actor in practice.
        - name: shm
          emptyDir:
            medium: Memory
            sizeLimit: 256Mi
        - name: iceoryx2
          emptyDir:
            medium: Memory
            sizeLimit: 16Mi
        # kubernetes.io/tls with tls.crt, tls.key and ca.crt (docs/DEPLOY.md).
        - name: tls
          secret:
            secretName: stride-tls
            defaultMode: 0440
        - name: token
          secret:
            secretName: stride-token
            defaultMode: 0440
  volumeClaimTemplates:
    # MCAP segments: the durable copy of every acknowledged chunk.
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 20Gi
