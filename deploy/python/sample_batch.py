"""Pull an adaptive-N-step batch from a running replay with grpcio.

    pip install grpcio grpcio-tools numpy
    python deploy/python/sample_batch.py 127.0.0.1:50051

The client stubs are generated at start from `proto/` with grpc_tools, so the
script always matches the server's contract. Tensors are little-endian f32.
"""

import pathlib
import sys
import tempfile

import numpy as np
from grpc_tools import protoc

ROOT = pathlib.Path(__file__).resolve().parents[2] / "proto" / "proto"


def load_stubs():
    out = pathlib.Path(tempfile.mkdtemp(prefix="stride-stubs-"))
    protos = [str(p) for p in (ROOT / "stride" / "v1").glob("*.proto")]
    code = protoc.main(["protoc", f"-I{ROOT}", f"--python_out={out}", f"--grpc_python_out={out}", *protos])
    if code != 0:
        raise SystemExit("protoc failed")
    sys.path.insert(0, str(out))
    from stride.v1 import replay_pb2, replay_pb2_grpc  # noqa: E402

    return replay_pb2, replay_pb2_grpc


def tensor(t):
    return np.frombuffer(t.data, dtype="<f4").reshape(tuple(t.shape))


def main(addr: str) -> None:
    import grpc

    pb, rpc = load_stubs()
    stub = rpc.ReplayServiceStub(grpc.insecure_channel(addr))
    batch = stub.Sample(pb.SampleRequest(batch_size=256, mode=pb.SAMPLE_MODE_ADAPTIVE, seed=1), timeout=10)
    obs, reward, discount, dt = tensor(batch.obs), tensor(batch.reward), tensor(batch.discount), tensor(batch.dt)
    n = np.asarray(batch.n)
    print("obs", obs.shape, "reward", reward.shape)
    for value in sorted(set(dt.tolist()), reverse=True):
        rows = dt == value
        print(f"dt {value:.4f}: rows {rows.sum():4d}  n {sorted(set(n[rows].tolist()))}  "
              f"mean reward {reward[rows].mean():.4f}  mean discount {discount[rows].mean():.4f}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051")
