"""Generates the Python gRPC stubs of ``proto/proto/stride/v1`` into
``stride_actor/pb/stride/v1`` (committed), with imports rewritten to live inside the
``stride_actor`` package. ``--check`` exits 1 if the committed stubs differ from a
fresh generation (``tests/tests/python_actor.rs`` runs it).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

from grpc_tools import protoc

HERE = pathlib.Path(__file__).resolve().parent
PROTO_ROOT = HERE.parent.parent / "proto" / "proto"
OUT = HERE / "stride_actor" / "pb"
FILES = ["stride/v1/chunk.proto", "stride/v1/replay.proto", "stride/v1/policy.proto"]


def generate(out: pathlib.Path) -> dict[str, str]:
    out.mkdir(parents=True, exist_ok=True)
    include = pathlib.Path(protoc.__file__).parent / "_proto"
    args = ["protoc", f"-I{PROTO_ROOT}", f"-I{include}", f"--python_out={out}", f"--grpc_python_out={out}"]
    if protoc.main(args + [str(PROTO_ROOT / f) for f in FILES]) != 0:
        raise SystemExit("protoc failed")
    files = {}
    for path in sorted(out.rglob("*.py")):
        text = path.read_text().replace("from stride.v1 import", "from stride_actor.pb.stride.v1 import")
        files[str(path.relative_to(out))] = text
    for rel in ["__init__.py", "stride/__init__.py", "stride/v1/__init__.py"]:
        files.setdefault(rel, "")
    return files


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="compare with the committed stubs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        fresh = generate(pathlib.Path(tmp))
    if args.check:
        stale = [rel for rel, text in fresh.items() if not (OUT / rel).exists() or (OUT / rel).read_text() != text]
        if stale:
            print(f"stale gRPC stubs (run python actor/python/generate_stubs.py): {stale}", file=sys.stderr)
            return 1
        return 0
    for rel, text in fresh.items():
        (OUT / rel).parent.mkdir(parents=True, exist_ok=True)
        (OUT / rel).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
