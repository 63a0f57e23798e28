"""d3rlpy's continuous CQL timed on the shapes of `stride bench learner`.

One "update" is `CQL.update(batch)`: exactly what `CQL.fit()` calls once per
gradient step (convert the numpy mini-batch to tensors, critic update with the
CQL regulariser and the Lagrangian alpha step, actor update with the
temperature step, Polyak update of the target critics), minus the replay
sampling and logging around it.

Shapes (as stride's `OwnedBatch::uniform(256, 4, 1, 0)` + `CqlConfig::paper`):
batch 256, observation dim 4, action dim 1, obs / next obs / actions / rewards
uniform in (-0.9, 0.9), terminals 0, discount 0.99 (gamma 0.99, interval 1),
10 sampled actions per CQL set, two critics with targets, hidden layers
h-h for the actor and both critics, h in (256, 64).

Run: bench/peers/.venv/bin/python bench/peers/d3rlpy_cql.py --seconds 5
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np
import torch

import d3rlpy
from d3rlpy.algos import CQLConfig
from d3rlpy.dataset import TransitionMiniBatch
from d3rlpy.models.encoders import VectorEncoderFactory
from peer_bench import cpu_model, cpu_ticks, steal_between

OBS_DIM = 4
ACT_DIM = 1
BATCH = 256
N_ACTION_SAMPLES = 10


def steal_since(start) -> float | None:
    return steal_between(start, cpu_ticks())


def make_config(hidden: int) -> CQLConfig:
    # Everything not set here is d3rlpy 2.8.1's default. Where those differ
    # from the CQL paper's / stride's `CqlConfig::paper`:
    # - alpha_learning_rate=1e-4, alpha_threshold=10.0, initial_alpha=1.0:
    #   d3rlpy tunes the regulariser weight alpha' by Lagrangian dual descent
    #   (an extra backward pass + Adam step per update). The paper's
    #   MuJoCo CQL(H) and stride use a fixed weight (with_lagrange=False).
    # - conservative_weight=5.0: the regulariser is scaled by 5 * alpha'
    #   (alpha' starting at 1); stride: fixed weight 5.
    # - soft_q_backup=False: the target is min Q_targ(s', tanh(mu(s'))), the
    #   policy's deterministic mean action, without entropy. The paper's code
    #   and stride sample a' ~ pi(s') (also without the entropy term).
    # - The regulariser is evaluated at s_t with the batch action (the public
    #   code's choice); stride's default (RegulariserState::Bootstrap) uses
    #   s_{t+n} with a_{t+n}. Same number of rows.
    # - actor_learning_rate=1e-4, temp_learning_rate=1e-4 (paper/stride: 3e-4
    #   for policy and alpha); critic_learning_rate=3e-4 as in the paper.
    #   Learning rates do not change the cost of an update.
    # - initial_temperature=1.0, target entropy -|A|, tau=0.005, gamma=0.99,
    #   Adam(betas=(0.9, 0.999), eps=1e-8), no gradient clipping: as in SAC.
    # - policy: tanh-squashed Gaussian with a linear log-std head clamped to
    #   [-20, 2]; critics: MeanQFunction on concat(obs, action), ReLU MLPs.
    encoder = VectorEncoderFactory(hidden_units=[hidden, hidden])
    return CQLConfig(
        batch_size=BATCH,
        n_action_samples=N_ACTION_SAMPLES,
        n_critics=2,
        actor_encoder_factory=encoder,
        critic_encoder_factory=encoder,
        compile_graph=False,  # default; d3rlpy only compiles on CUDA anyway
    )


def make_batch(seed: int) -> TransitionMiniBatch:
    rng = np.random.default_rng(seed)

    def u(*shape):
        return rng.uniform(-0.9, 0.9, size=shape).astype(np.float32)

    return TransitionMiniBatch(
        observations=u(BATCH, OBS_DIM),
        actions=u(BATCH, ACT_DIM),
        rewards=u(BATCH, 1),
        next_observations=u(BATCH, OBS_DIM),
        next_actions=u(BATCH, ACT_DIM),  # unused by CQL
        terminals=np.zeros((BATCH, 1), dtype=np.float32),
        intervals=np.ones((BATCH, 1), dtype=np.float32),
        # Only read when returns-to-go are needed (Cal-QL), not by CQL.
        transitions=[],
    )


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def measure(hidden: int, threads: int, seconds: float, windows: int,
            warmup: int, seed: int) -> dict:
    d3rlpy.seed(seed)
    algo = make_config(hidden).create(device="cpu:0")
    # d3rlpy 2.8.1: LearnableBase.create_impl(observation_shape, action_size)
    # (what fit()/build_with_dataset() call with the dataset's shapes).
    algo.create_impl((OBS_DIM,), ACT_DIM)
    impl = algo.impl
    batch = make_batch(seed)

    metrics = {}
    t0 = time.perf_counter()
    for _ in range(warmup):
        metrics = algo.update(batch)
    warmup_s = time.perf_counter() - t0

    ticks = cpu_ticks()
    results = []
    for _ in range(windows):
        n = 0
        start = time.perf_counter()
        while True:
            metrics = algo.update(batch)
            n += 1
            elapsed = time.perf_counter() - start
            if elapsed >= seconds:
                break
        results.append({"updates": n, "seconds": elapsed,
                        "updates_per_s": n / elapsed})
    steal = steal_since(ticks)

    rates = [w["updates_per_s"] for w in results]
    median = statistics.median(rates)
    # the window whose rate is the median (the upper one for an even count)
    med_w = sorted(results, key=lambda w: w["updates_per_s"])[len(results) // 2]
    return {
        "hidden": [hidden, hidden],
        "threads": threads,
        "warmup_updates": warmup,
        "warmup_seconds": warmup_s,
        "windows": results,
        "updates_per_s_median": median,
        "updates_per_s_best": max(rates),
        "median_window": med_w,
        "steal_percent": steal,
        "params": {
            "policy": n_params(impl.policy),
            "critics": n_params(impl.q_function),
            "critic_count": len(impl.q_function),
        },
        "last_metrics": {k: float(v) for k, v in metrics.items()},
        "finite": all(np.isfinite(float(v)) for v in metrics.values()),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2,
                   help="torch.set_num_threads (default 2, as stride)")
    p.add_argument("--seconds", type=float, default=5.0,
                   help="length of one timing window (default 5)")
    p.add_argument("--windows", type=int, default=3,
                   help="timing windows per size (default 3)")
    p.add_argument("--warmup", type=int, default=10,
                   help="untimed updates before the windows (default 10, as "
                        "stride bench learner)")
    p.add_argument("--sizes", default="256,64",
                   help="comma-separated hidden widths (default 256,64)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    sizes = [int(s) for s in args.sizes.split(",") if s]

    info = {
        "d3rlpy": d3rlpy.__version__,
        "torch": torch.__version__,
        "torch_cuda_build": torch.version.cuda,  # None for a +cpu wheel
        "numpy": np.__version__,
        "python": platform.python_version(),
        "cpu_model": cpu_model(),
        "cpus_online": os.cpu_count(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "mkl": torch.backends.mkl.is_available(),
        "mkldnn": torch.backends.mkldnn.is_available(),
        "torch_threads": torch.get_num_threads(),
        "device": "cpu:0",
        "loadavg": os.getloadavg(),
    }
    print(f"machine: {info['cpus_online']} CPUs ({info['cpu_model']}); "
          f"torch CPU capability {info['cpu_capability']}; "
          f"MKL {info['mkl']}, oneDNN {info['mkldnn']}; "
          f"load average {info['loadavg'][0]:.2f}", flush=True)
    print(f"d3rlpy {info['d3rlpy']}, torch {info['torch']} "
          f"(CUDA build: {info['torch_cuda_build']}, running on CPU), "
          f"numpy {info['numpy']}, python {info['python']}, "
          f"torch threads {info['torch_threads']}", flush=True)
    print(f"CQL update, obs {OBS_DIM}, act {ACT_DIM}, batch {BATCH}, "
          f"{N_ACTION_SAMPLES} CQL actions; {args.warmup} warm-up updates, "
          f"then {args.windows} window(s) of {args.seconds:g} s", flush=True)

    busy = info["loadavg"][0]
    if busy > 0.5:
        print(f"WARNING: 1-minute load average {busy:.2f} before the run: "
              "other processes are using the CPUs. Multi-threaded torch "
              "(OpenMP) slows down by up to tens of times when its threads "
              "are descheduled; treat these numbers as a smoke test.",
              flush=True)

    results = []
    for h in sizes:
        r = measure(h, args.threads, args.seconds, args.windows,
                    args.warmup, args.seed)
        results.append(r)
        for i, w in enumerate(r["windows"]):
            print(f"  {h}-{h} window {i + 1}: {w['updates_per_s']:.1f} "
                  f"updates/s ({w['updates']} updates in "
                  f"{w['seconds']:.2f} s)", flush=True)
        m = r["median_window"]
        steal = ("n/a" if r["steal_percent"] is None
                 else f"{r['steal_percent']:.1f} %")
        print(f"d3rlpy {info['d3rlpy']} torch {info['torch']} CQL {h}-{h} "
              f"threads {args.threads}: {r['updates_per_s_median']:.1f} "
              f"updates/s ({m['updates']} updates in {m['seconds']:.2f} "
              f"seconds; median of {len(r['windows'])} windows, best "
              f"{r['updates_per_s_best']:.1f}; steal {steal})", flush=True)
        if not r["finite"]:
            print(f"WARNING: non-finite losses at {h}-{h}: "
                  f"{r['last_metrics']}", file=sys.stderr)

    print(json.dumps({"bench": "d3rlpy_cql", **info, "results": results}))
    return 0 if all(r["finite"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
