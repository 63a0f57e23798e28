#!/usr/bin/env bash
# Creates bench/peers/.venv-jaxcql for jaxcql_cql.py (young-geng/JaxCQL's ConservativeSAC on
# jax 0.10.2's CPU backend, flax 0.12.8, optax 0.2.9, distrax 0.1.9, ml-collections 1.1.0,
# mlxu 0.2.0) from requirements-jaxcql.txt (every package pinned). Idempotent: a second run
# with an unchanged requirement file only checks the imports and exits. Delete .venv-jaxcql to
# start over.
#
# JaxCQL itself is not a package: clone it at the pinned commit and point JAXCQL_DIR (or
# jaxcql_cql.py --jaxcql-dir) at the checkout (bench/peers/README.md, "JaxCQL"). With
# JAXCQL_DIR set, this script also runs one update through jaxcql_cql.py (it jit-compiles
# first: tens of seconds).
#
# PYTHON selects the interpreter (default python3; jax 0.10 needs 3.11 or newer).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv-jaxcql"
python="${PYTHON:-python3}"
req="requirements-jaxcql.txt"
# shellcheck source=setup_common.sh
source "$here/setup_common.sh"

ensure_venv setup_jaxcql.sh "$venv"


stamp="$venv/.stride-peers-installed"
want="$req $(sha256sum < "$here/$req" | cut -d' ' -f1)"
imports="import jax, flax, optax, distrax, ml_collections, mlxu.jax_utils"
if venv_current "$venv" "$stamp" "$want" "$imports"; then
    echo "setup_jaxcql.sh: $venv is up to date ($req)"
    smoke_update setup_jaxcql.sh "$venv" JAXCQL_DIR jaxcql_cql.py "JaxCQL"
    exit 0
fi

echo "setup_jaxcql.sh: installing $req into $venv"
(cd "$here" && "$venv/bin/python" -m pip install --no-cache-dir --disable-pip-version-check -r "$req")
"$venv/bin/python" -m pip check
JAX_PLATFORMS=cpu "$venv/bin/python" - <<'PY'
import distrax, flax, jax, jax.numpy as jnp, ml_collections, mlxu.jax_utils, optax

print("setup_jaxcql.sh: jax", jax.__version__, "flax", flax.__version__, "optax", optax.__version__,
      "distrax", distrax.__version__, "backend", jax.default_backend())
# A tanh-Gaussian sample through distrax, as JaxCQL's policy draws one.
dist = distrax.Transformed(distrax.MultivariateNormalDiag(jnp.zeros((2, 3)), jnp.ones((2, 3))),
                           distrax.Block(distrax.Tanh(), ndims=1))
sample, log_prob = dist.sample_and_log_prob(seed=jax.random.PRNGKey(0))
assert sample.shape == (2, 3) and bool(jnp.all(jnp.isfinite(log_prob)))
PY
echo "$want" > "$stamp"
smoke_update setup_jaxcql.sh "$venv" JAXCQL_DIR jaxcql_cql.py "JaxCQL"
echo "setup_jaxcql.sh: done ($(du -sh "$venv" | cut -f1) in $venv)"
