"""The learner's policy file read in numpy: the ``stride-tanh-gaussian-v1``
safetensors format (``policy/src/weights.rs`` is its owner and documents it), for
exporting it to other tools (:mod:`stride_actor.onnx_export`).

Actors do not act with this: a learned behaviour acts through the Rust forward
pass (``stride_actor._native.LearnedPolicy``), the learner's own. A δt-conditioned
policy takes ``obs ++ [(δt − mean) / std]`` over its training δts (population std).

Layout
------
- :class:`TanhGaussianPolicy` — parse and check the file's tensors and metadata.
"""

from __future__ import annotations

import json

import numpy as np
from safetensors.numpy import load as load_safetensors

FORMAT = "stride-tanh-gaussian-v1"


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
