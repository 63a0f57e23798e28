#!/usr/bin/env bash
# Creates (or reuses) the Python actors' venv: actor/python/.venv with the pins of
# requirements.txt and stride_actor installed editable. Idempotent and safe to run
# from parallel tests (flock); rebuilt when requirements.txt, pyproject.toml or the
# base interpreter changes (stride_actor itself is editable: edits need no rebuild).
# Prints the venv's python on stdout. Needs python3 ≥ 3.11 (onnxruntime; the
# extension's abi3 floor) with venv (Debian: python3-venv), PyPI and cargo.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${STRIDE_ACTOR_VENV:-$here/.venv}"
python="${STRIDE_BASE_PYTHON:-python3}"
mkdir -p "$(dirname "$venv")"
exec 9>"$venv.lock"
flock 9
stamp="$( (cat "$here/requirements.txt" "$here/pyproject.toml"; "$python" --version) | sha256sum | cut -c1-16)"
# The extension module stride_actor._native (actor/python-ext) is built by cargo
# in the workspace's dev profile and target dir, so it shares the build of
# `cargo test --workspace`; it is rebuilt whenever its Rust sources change (a
# no-op cargo call otherwise), and put in place by rename, so a running actor
# keeps the file it loaded.
build_native() {
  local root target built
  root="$(cd "$here/../.." && pwd)"
  target="${CARGO_TARGET_DIR:-$root/target}"
  (cd "$root" && cargo build --quiet -p stride-actor-python) >&2
  built="$target/debug/lib_native.so"
  if ! cmp -s "$built" "$here/stride_actor/_native.abi3.so"; then
    cp "$built" "$here/stride_actor/_native.abi3.so.tmp"
    mv -f "$here/stride_actor/_native.abi3.so.tmp" "$here/stride_actor/_native.abi3.so"
  fi
}
if [[ -x "$venv/bin/python" && -f "$venv/.stamp" && "$(cat "$venv/.stamp")" == "$stamp" ]]; then
  build_native
  echo "$venv/bin/python"
  exit 0
fi
rm -rf "$venv"
"$python" -m venv "$venv" >&2
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$here/requirements.txt" >&2
build_native
# Editable: the package's Python files from this checkout (maturin's .pth), the
# extension from build_native.
PATH="$venv/bin:$PATH" "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e "$here" >&2
build_native
echo "$stamp" > "$venv/.stamp"
echo "$venv/bin/python"
