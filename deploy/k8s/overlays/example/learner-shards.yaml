# The learner reads from every shard: one --replay per replay pod, in ordinal
# order (tests/tests/k8s_manifests.rs checks they match the replay's replicas).
# A strategic-merge patch replaces a list of strings whole, so every argument
# of the base is repeated here.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: learner
spec:
  template:
    spec:
      containers:
        - name: learner
          args:
            - learner
            - --config
            - /etc/stride/learner.toml
            - --replay
            - https://replay-0.replay:50051
            - --replay
            - https://replay-1.replay:50051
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
            - --tls-cert
            - /etc/stride/tls/tls.crt
            - --tls-key
            - /etc/stride/tls/tls.key
