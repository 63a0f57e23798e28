"""The learner's policy in numpy: the ``stride-tanh-gaussian-v1`` safetensors format
(``policy/src/weights.rs`` is its owner and documents it), its forward pass, and a
follower of the learner's ``WatchPolicy`` stream.

Forward pass, as in Rust: hidden layers ``relu(x · kernel + bias)``, the last layer
``x · kernel + bias`` → ``[mean | raw_log_std]``; ``log_std = clamp(m · raw + b, −20,
2)``; the action is ``action_scale · tanh(mean)`` (deterministic) or ``action_scale ·
tanh(mean + exp(log_std) · ε)``. A δt-conditioned policy takes ``obs ++ [(δt − mean) /
std]`` over its training δts (population std) and refuses any other δt.

Layout
------
- :class:`TanhGaussianPolicy` — parse, act.
- :class:`PolicyFollower` — a thread that keeps the latest published version.
"""

from __future__ import annotations

import json
import logging
import threading
import time

import grpc
import numpy as np
from safetensors.numpy import load as load_safetensors

from .channel import Endpoint
from .pb.stride.v1 import policy_pb2, policy_pb2_grpc

log = logging.getLogger("stride_actor.policy")

FORMAT = "stride-tanh-gaussian-v1"
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
DT_MATCH = 1e-9


class PolicyFormatError(ValueError):
    """Not a policy file of this format."""


def _metadata(raw: bytes) -> dict[str, str]:
    # safetensors' numpy loader drops metadata; the header is JSON after an 8-byte length.
    if len(raw) < 8:
        raise PolicyFormatError("file shorter than a safetensors header")
    n = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8 : 8 + n])
    return dict(header.get("__metadata__") or {})


class TanhGaussianPolicy:
    """A loaded policy."""

    def __init__(self, raw: bytes):
        meta = _metadata(raw)
        if meta.get("format") != FORMAT:
            raise PolicyFormatError(f"format: expected {FORMAT}, found {meta.get('format')!r}")
        tensors = load_safetensors(raw)
        try:
            self.obs_dim = int(meta["obs_dim"])
            self.act_dim = int(meta["act_dim"])
            layers = int(meta["layers"])
        except (KeyError, ValueError) as e:
            raise PolicyFormatError(f"metadata: {e}") from e
        self.action_scale = np.float32(float(meta.get("action_scale", "1")))
        self.version = int(meta.get("version", "0"))
        self.step = int(meta.get("step", "0"))
        self.kernels = [tensors[f"policy.layers.{i}.kernel"].astype(np.float32) for i in range(layers)]
        self.biases = [tensors[f"policy.layers.{i}.bias"].astype(np.float32) for i in range(layers)]
        self.log_std_multiplier = np.float32(tensors["policy.log_std_multiplier"][0])
        self.log_std_offset = np.float32(tensors["policy.log_std_offset"][0])
        self.dt_values: list[float] | None
        if "dt_values" in meta:
            self.dt_values = [float(v) for v in meta["dt_values"].split(",")]
            n = len(self.dt_values)
            mean = sum(self.dt_values) / n
            var = sum((v - mean) ** 2 for v in self.dt_values) / n
            self.dt_mean, self.dt_std = mean, (var**0.5 if var > 0 else 1.0)
        else:
            self.dt_values = None
            self.dt_mean, self.dt_std = 0.0, 1.0
        expected_in = self.obs_dim + (1 if self.dt_values is not None else 0)
        if self.kernels[0].shape[0] != expected_in or self.kernels[-1].shape[1] != 2 * self.act_dim:
            raise PolicyFormatError(
                f"shapes: first kernel {self.kernels[0].shape}, last {self.kernels[-1].shape} "
                f"for obs {self.obs_dim} act {self.act_dim}"
            )

    @classmethod
    def from_file(cls, path: str) -> TanhGaussianPolicy:
        with open(path, "rb") as f:
            return cls(f.read())

    @property
    def dt_conditioned(self) -> bool:
        return self.dt_values is not None

    def dt_feature(self, dt: float) -> np.float32:
        if self.dt_values is None:
            return np.float32(0.0)
        if not np.isfinite(dt) or not any(abs(v - dt) <= DT_MATCH for v in self.dt_values):
            raise ValueError(f"dt: {dt} is not a δt this policy was trained on ({self.dt_values})")
        return np.float32((dt - self.dt_mean) / self.dt_std)

    def net(self, obs: np.ndarray, dt: float) -> np.ndarray:
        """The network output ``[rows, 2·act_dim]`` for ``obs [rows, obs_dim]``."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        if not np.all(np.isfinite(x)):
            raise ValueError("obs: not finite")
        if self.dt_values is not None:
            x = np.concatenate([x, np.full((x.shape[0], 1), self.dt_feature(dt), dtype=np.float32)], axis=1)
        for i, (w, b) in enumerate(zip(self.kernels, self.biases, strict=True)):
            x = x @ w + b
            if i + 1 < len(self.kernels):
                x = np.maximum(x, np.float32(0.0))
        return x

    def act(self, obs: np.ndarray, dt: float, deterministic: bool, eps: np.ndarray | None = None) -> np.ndarray:
        """Actions ``[rows, act_dim]`` in environment units."""
        out = self.net(obs, dt)
        mean, raw = out[:, : self.act_dim], out[:, self.act_dim :]
        if deterministic:
            u = mean
        else:
            if eps is None:
                raise ValueError("eps: noise is needed for a stochastic action")
            log_std = np.clip(self.log_std_multiplier * raw + self.log_std_offset, LOG_STD_MIN, LOG_STD_MAX)
            u = mean + np.exp(log_std) * np.asarray(eps, dtype=np.float32).reshape(mean.shape)
        return (np.tanh(u) * self.action_scale).astype(np.float32)


class PolicyFollower:
    """Keeps the latest policy version the learner publishes (``WatchPolicy``),
    reconnecting from the last version received. ``addr`` is ``http://host:port`` or
    ``https://host:port`` with the PEM CA ``tls_ca`` (:class:`~stride_actor.channel.Endpoint`)."""

    def __init__(
        self,
        addr: str | Endpoint,
        token: str | None = None,
        tls_ca: str | None = None,
        interrupt: threading.Event | None = None,
    ):
        self.endpoint = addr if isinstance(addr, Endpoint) else Endpoint(addr, tls_ca)
        # The actor's stop flag: a wait for the first version ends when it is set.
        self.interrupt = interrupt or threading.Event()
        self.metadata = (("authorization", f"Bearer {token}"),) if token else ()
        self._policy: TanhGaussianPolicy | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._first = threading.Event()
        self._thread = threading.Thread(target=self._run, name="policy-follower", daemon=True)
        self._thread.start()

    @property
    def policy(self) -> TanhGaussianPolicy | None:
        with self._lock:
            return self._policy

    def wait_first(self, timeout: float) -> TanhGaussianPolicy | None:
        """The first version, waiting up to `timeout` seconds or until `interrupt` is set."""
        deadline = time.monotonic() + timeout
        while not self._first.wait(min(0.1, max(0.0, deadline - time.monotonic()))):
            if self.interrupt.is_set() or time.monotonic() >= deadline:
                break
        return self.policy

    def _run(self) -> None:
        after: int | None = None
        while not self._stop.is_set():
            try:
                with self.endpoint.channel() as channel:
                    stub = policy_pb2_grpc.PolicyServiceStub(channel)
                    request = policy_pb2.WatchPolicyRequest()
                    if after is not None:
                        request.after_version = after
                    for update in stub.WatchPolicy(request, metadata=self.metadata):
                        policy = TanhGaussianPolicy(update.safetensors)
                        with self._lock:
                            self._policy = policy
                        after = update.version
                        self._first.set()
                        if self._stop.is_set():
                            return
            except grpc.RpcError as e:
                if self._stop.is_set():
                    return
                details = e.details() if hasattr(e, "details") else str(e)
                code = e.code() if hasattr(e, "code") else e
                log.info(
                    "WatchPolicy interrupted, reconnecting: %s: %s",
                    code,
                    self.endpoint.explain(details or ""),
                )
                time.sleep(0.2)

    def close(self) -> None:
        self._stop.set()
