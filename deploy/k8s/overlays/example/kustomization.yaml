# An example deployment: two replay shards, each with one co-located pendulum
# actor (iceoryx2, δt 0.01), two remote pendulum actors (gRPC Insert, δt 0.02
# into shard 1 and δt 0.005 into shard 0) following the learner's policy, and
# the learner reading both shards.
#
#   kubectl kustomize deploy/k8s/overlays/example     # render
#   kubectl apply -k deploy/k8s/overlays/example      # apply (docs/DEPLOY.md first: secrets)
#
# `bases:` and `patchesStrategicMerge:` rather than `resources: [../../base]`
# and `patches:`: kustomize v2.0.3 (kubectl 1.20, Debian bookworm) knows only
# these, and kustomize v5 still accepts them (with a deprecation warning).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization

bases:
  - ../../base

resources:
  - remote-actors.yaml

patchesStrategicMerge:
  - replay-shards.yaml
  - learner-shards.yaml

configMapGenerator:
  - name: actor-config
    files:
      - actor.toml

# The bearer token of replay Insert and the learner's policy RPCs. The file in
# git is a placeholder that stride refuses (it has spaces and is no token):
# put a real one there before applying, e.g. `openssl rand -hex 32 >
# secrets/token`, and keep it out of git, or remove this generator and create
# the Secret `stride-token` yourself (docs/DEPLOY.md, "Secrets").
#
# The TLS Secret `stride-tls` is not generated: it is created beforehand with
# kubectl (docs/DEPLOY.md), since its certificate must name the services.
secretGenerator:
  - name: stride-token
    files:
      - token=secrets/token

images:
  - name: stride
    newName: registry.example.com/stride
    newTag: "0.1.0"
  - name: stride-python-actor
    newName: registry.example.com/stride-python-actor
    newTag: "0.1.0"
