#!/usr/bin/env bash
# Creates (or reuses) the Python actors' venv: actor/python/.venv with the pins of
# requirements.txt and stride_actor installed editable. Idempotent and safe to run
# from parallel tests (flock); rebuilt when requirements.txt, pyproject.toml or the
# base interpreter changes (stride_actor itself is editable: edits need no rebuild).
# Prints the venv's python on stdout. Needs python3 ≥ 3.11 (onnxruntime) with venv (Debian:
# python3-venv) and PyPI.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${STRIDE_ACTOR_VENV:-$here/.venv}"
python="${STRIDE_BASE_PYTHON:-python3}"
mkdir -p "$(dirname "$venv")"
exec 9>"$venv.lock"
flock 9
stamp="$( (cat "$here/requirements.txt" "$here/pyproject.toml"; "$python" --version) | sha256sum | cut -c1-16)"
if [[ -x "$venv/bin/python" && -f "$venv/.stamp" && "$(cat "$venv/.stamp")" == "$stamp" ]]; then
  echo "$venv/bin/python"
  exit 0
fi
rm -rf "$venv"
"$python" -m venv "$venv" >&2
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$here/requirements.txt" >&2
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e "$here" >&2
echo "$stamp" > "$venv/.stamp"
echo "$venv/bin/python"
