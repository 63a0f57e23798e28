# Two shards (replay-0.replay, replay-1.replay), each with a co-located actor.
#
# Co-located actors publish over iceoryx2, i.e. shared memory on one host, so
# they are containers in the shard's pod, never pods of their own: only
# containers of one pod can share the tmpfs volumes iceoryx2 needs. What
# iceoryx2 0.10 needs there:
#   - /dev/shm: the `shm` emptyDir (medium Memory) of the base, mounted by
#     every container (shared memory segments /dev/shm/iox2_*);
#   - /tmp/iceoryx2: the `iceoryx2` emptyDir of the base (its root path:
#     services/ with the static service files, nodes/ with each process's
#     node files and lock, the event sockets);
#   - the same uid as the replay (the pod's runAsUser): it creates all of
#     these owner-only.
# It does not need `shareProcessNamespace`: it tells a dead node (a killed
# replay or actor) from a live one by a file lock in nodes/, which works across
# the containers' PID namespaces on a shared volume; it sends no signals and
# looks up no PIDs.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
spec:
  replicas: 2
  template:
    spec:
      containers:
        - name: actor-dt-0-01
          image: stride:latest
          args:
            - actor
            - --config
            - /etc/stride/actor.toml
            - --dt
            - "0.01"
            # Unique among the actors of its shard (each shard is its own replay).
            - --actor-id
            - "1"
            # Its own seed per shard: replay-0's actor 0, replay-1's actor 1.
            - --seed
            - $(POD_INDEX)
          env:
            # The pod's ordinal (Kubernetes >= 1.28 labels StatefulSet pods with it).
            - name: POD_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.labels['apps.kubernetes.io/pod-index']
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
            - name: shm
              mountPath: /dev/shm
            - name: iceoryx2
              mountPath: /tmp/iceoryx2
            - name: actor-config
              mountPath: /etc/stride/actor.toml
              subPath: actor.toml
              readOnly: true
      volumes:
        - name: actor-config
          configMap:
            name: actor-config
