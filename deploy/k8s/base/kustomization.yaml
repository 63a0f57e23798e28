# stride on Kubernetes: the parts every deployment has (docs/DEPLOY.md, "Kubernetes").
#
#   replay   StatefulSet + headless Service: one shard per pod, replay-<i>.replay:50051
#   learner  StatefulSet (one pod) + Service learner:50052
#
# Actors are not here: a deployment adds them (overlays/example) as containers in
# the shard pods (iceoryx2) or as their own Deployments (gRPC Insert).
#
# Written for both kustomize v5 (kubectl >= 1.27) and the kustomize v2.0.3 inside
# kubectl 1.20 (Debian bookworm's kubernetes-client): only `resources:` with
# files, `configMapGenerator`, `images`, and in the overlay `bases:` and
# `patchesStrategicMerge:` (no `patches:`, `replicas:`, `labels:` or
# directories under `resources:`, which kustomize 2 does not know).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization

resources:
  - replay-service.yaml
  - replay-statefulset.yaml
  - learner-service.yaml
  - learner-statefulset.yaml

# The learner's settings; the name gets a content hash, so editing learner.toml
# rolls the learner.
configMapGenerator:
  - name: learner-config
    files:
      - learner.toml

images:
  - name: stride
    newTag: latest
  - name: stride-python-actor
    newTag: latest
