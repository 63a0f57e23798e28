# syntax=docker/dockerfile:1
#
# stride's container images (docs/DEPLOY.md, "Kubernetes"):
#
#   docker build --target runtime      -t stride:latest .
#   docker build --target python-actor -t stride-python-actor:latest .
#
# runtime:      the `stride` binary (every service and the Rust actors), nothing else.
# python-actor: the same binary plus python3 and the Python actors' venv
#               (actor/python, pinned by actor/python/requirements.txt).
#
# Both run as the non-root user `stride` (uid/gid 10001), the uid the manifests
# in deploy/k8s run every container as (iceoryx2 needs one uid per pod).
#
# The workspace is built in /opt/stride because the binary looks for the
# Python actors in the source tree it was built from (actor/src/python.rs,
# `package_dir`): the python-actor image puts actor/python there.
# Needs BuildKit (the default builder of Docker >= 23) for the cache mounts.

ARG RUST_IMAGE=rust:1.95-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

# ---------------------------------------------------------------- builder
FROM ${RUST_IMAGE} AS builder
WORKDIR /opt/stride
# protoc comes from the protoc-bin-vendored crate: nothing to install.
# The source tree (.dockerignore keeps target/, runs/, venvs and docs out, so
# only source changes invalidate this layer), then one release build. The
# cache mounts keep the crates.io downloads and the compiled dependencies
# between builds, so a source change recompiles only the workspace crates.
COPY . .
RUN --mount=type=cache,id=stride-cargo-registry,target=/usr/local/cargo/registry \
    --mount=type=cache,id=stride-cargo-git,target=/usr/local/cargo/git \
    --mount=type=cache,id=stride-target,target=/opt/stride/target \
    cargo build --release --locked -p stride-deploy \
    && install -D -m 0755 target/release/stride /out/stride

# ---------------------------------------------------------------- base
# What both images share: CA certificates and the unprivileged user.
FROM ${RUNTIME_IMAGE} AS base
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 stride \
    && useradd --system --uid 10001 --gid stride --home-dir /nonexistent --no-create-home --shell /usr/sbin/nologin stride

# ---------------------------------------------------------------- python-actor
# python3 (3.11 in bookworm) and the venv as setup_venv.sh makes it, in layers
# ordered by how often they change: interpreter, pinned requirements, the
# stride_actor package, the binary.
FROM base AS python-actor
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-venv \
    && rm -rf /var/lib/apt/lists/*
ENV VENV=/opt/stride/actor/python/.venv
COPY actor/python/requirements.txt actor/python/pyproject.toml /opt/stride/actor/python/
RUN python3 -m venv "$VENV" \
    && "$VENV/bin/python" -m pip install --no-cache-dir --disable-pip-version-check \
       -r /opt/stride/actor/python/requirements.txt
COPY actor/python /opt/stride/actor/python
# stride_actor editable (as setup_venv.sh installs it), and setup_venv.sh's stamp
# (same inputs: requirements.txt, pyproject.toml, the base interpreter's version)
# so that the script, if it is ever run here, reuses this venv instead of rebuilding it.
# The venv stays root-owned: the actors only read it.
RUN "$VENV/bin/python" -m pip install --no-cache-dir --disable-pip-version-check \
       --no-deps --no-build-isolation -e /opt/stride/actor/python \
    && (cat /opt/stride/actor/python/requirements.txt /opt/stride/actor/python/pyproject.toml; python3 --version) \
       | sha256sum | cut -c1-16 > "$VENV/.stamp"
# `stride` runs Python actors with this interpreter (actor/src/python.rs) instead
# of running setup_venv.sh; `python -m stride_actor` finds the venv's python first.
ENV STRIDE_PYTHON=/opt/stride/actor/python/.venv/bin/python \
    PATH=/opt/stride/actor/python/.venv/bin:$PATH
COPY --from=builder /out/stride /usr/local/bin/stride
USER 10001:10001
WORKDIR /opt/stride/actor/python
ENTRYPOINT ["stride"]
CMD ["--help"]

# ---------------------------------------------------------------- runtime
# The default target (`docker build .`): the binary alone.
FROM base AS runtime
COPY --from=builder /out/stride /usr/local/bin/stride
USER 10001:10001
WORKDIR /tmp
ENTRYPOINT ["stride"]
CMD ["--help"]
