# Remote actors: one Deployment per δt, each publishing over gRPC Insert to one
# named shard (`--replay https://replay-<i>.replay:50051`; the headless Service
# gives every shard pod its own name), so a δt's data goes where it is sent
# and a shard's load is chosen here, not by a load balancer.
#
# replicas 1 and Recreate: the actor id is in the command line, and two pods
# with one id (a scaled or rolling Deployment) would break the shard's
# per-actor sequence checks. Actor ids are unique per shard: on replay-0 the
# co-located actor is 1 and actor-dt-0-005 is 3, on replay-1 the co-located
# actor is 1 and actor-dt-0-02 is 2.
#
# No --episodes: a container that exits is restarted, and a restarted actor
# counts its sequence from 0 and would replay its seed's episodes again. These
# run until stopped; for a fixed-size dataset run the same container as a Job
# with --episodes.
---
# δt 0.02, writing to shard 1 over gRPC Insert (https, token).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor-dt-0-02
  labels:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: actor
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: stride
      app.kubernetes.io/component: actor
      app.kubernetes.io/instance: actor-dt-0-02
  template:
    metadata:
      labels:
        app.kubernetes.io/name: stride
        app.kubernetes.io/component: actor
        app.kubernetes.io/instance: actor-dt-0-02
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: actor
          image: stride:latest
          args:
            - actor
            - --config
            - /etc/stride/actor.toml
            - --dt
            - "0.02"
            - --actor-id
            - "2"
            - --seed
            - "100"
            - --replay
            - https://replay-1.replay:50051
            - --token-file
            - /etc/stride/token/token
            - --tls-ca
            - /etc/stride/tls/ca.crt
            # Act with the learner's latest policy (plus the configured noise).
            - --learner
            - https://learner:50052
          resources:
            requests:
              cpu: 250m
              memory: 128Mi
            limits:
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: [ALL]
          volumeMounts:
            - name: actor-config
              mountPath: /etc/stride/actor.toml
              subPath: actor.toml
              readOnly: true
            - name: tls
              mountPath: /etc/stride/tls
              readOnly: true
            - name: token
              mountPath: /etc/stride/token
              readOnly: true
      volumes:
        - name: actor-config
          configMap:
            name: actor-config
        # The CA only: an actor verifies the services and holds no key.
        - name: tls
          secret:
            secretName: stride-tls
            defaultMode: 0440
            items:
              - key: ca.crt
                path: ca.crt
        - name: token
          secret:
            secretName: stride-token
            defaultMode: 0440
---
# δt 0.005, writing to shard 0 over gRPC Insert (https, token).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor-dt-0-005
  labels:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: actor
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: stride
      app.kubernetes.io/component: actor
      app.kubernetes.io/instance: actor-dt-0-005
  template:
    metadata:
      labels:
        app.kubernetes.io/name: stride
        app.kubernetes.io/component: actor
        app.kubernetes.io/instance: actor-dt-0-005
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: actor
          image: stride:latest
          args:
            - actor
            - --config
            - /etc/stride/actor.toml
            - --dt
            - "0.005"
            - --actor-id
            - "3"
            - --seed
            - "101"
            - --replay
            - https://replay-0.replay:50051
            - --token-file
            - /etc/stride/token/token
            - --tls-ca
            - /etc/stride/tls/ca.crt
            # Act with the learner's latest policy (plus the configured noise).
            - --learner
            - https://learner:50052
          resources:
            requests:
              cpu: 250m
              memory: 128Mi
            limits:
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: [ALL]
          volumeMounts:
            - name: actor-config
              mountPath: /etc/stride/actor.toml
              subPath: actor.toml
              readOnly: true
            - name: tls
              mountPath: /etc/stride/tls
              readOnly: true
            - name: token
              mountPath: /etc/stride/token
              readOnly: true
      volumes:
        - name: actor-config
          configMap:
            name: actor-config
        # The CA only: an actor verifies the services and holds no key.
        - name: tls
          secret:
            secretName: stride-tls
            defaultMode: 0440
            items:
              - key: ca.crt
                path: ca.crt
        - name: token
          secret:
            secretName: stride-token
            defaultMode: 0440
