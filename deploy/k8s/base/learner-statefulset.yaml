# The learner: a StatefulSet of one rather than a Deployment with a claim. A
# StatefulSet never runs two pods of the same identity, so two learners never
# write one checkpoint directory (a Deployment's rolling update starts the new
# pod before the old one stops; with a ReadWriteOnce claim on another node it
# would hang, on the same node both would write), and the claim
# (data-learner-0) is created with the pod and kept when it is deleted.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: learner
  labels:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: learner
spec:
  serviceName: learner
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: stride
      app.kubernetes.io/component: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: stride
        app.kubernetes.io/component: learner
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: learner
          image: stride:latest
          args:
            - learner
            - --config
            - /etc/stride/learner.toml
            # One --replay per shard (replay-<i>.replay for i < the replay's
            # replicas); the overlay lists its shards.
            - --replay
            - https://replay-0.replay:50051
            - --listen
            - 0.0.0.0:50052
            - --checkpoint-dir
            - /data/checkpoints
            - --resume
            - --metrics-listen
            - 0.0.0.0:9464
            - --health-listen
            - 0.0.0.0:50060
            - --token-file
            - /etc/stride/token/token
            # The replay's reads need a token too.
            - --replay-token-file
            - /etc/stride/token/token
            - --tls-cert
            - /etc/stride/tls/tls.crt
            - --tls-key
            - /etc/stride/tls/tls.key
          ports:
            - name: grpc
              containerPort: 50052
            - name: metrics
              containerPort: 9464
            - name: health
              containerPort: 50060
          startupProbe:
            grpc:
              port: 50060
            periodSeconds: 5
            failureThreshold: 60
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
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: [ALL]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: config
              mountPath: /etc/stride/learner.toml
              subPath: learner.toml
              readOnly: true
            - name: tls
              mountPath: /etc/stride/tls
              readOnly: true
            - name: token
              mountPath: /etc/stride/token
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: learner-config
        - name: tls
          secret:
            secretName: stride-tls
            defaultMode: 0440
        - name: token
          secret:
            secretName: stride-token
            defaultMode: 0440
  volumeClaimTemplates:
    # Checkpoints (/data/checkpoints) and the metrics lines.
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 5Gi
