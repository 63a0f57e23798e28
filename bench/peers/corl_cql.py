"""CORL's continuous CQL timed on the shapes of `stride bench learner`, beside d3rlpy_cql.py.

The code timed is CORL's own: `ContinuousCQL.train(batch)` from `algorithms/offline/cql.py`
of corl-team/CORL at commit eeeeef2671235fcce3a3eb255576a207d78840e6 (the source tree comes
from `--corl-dir` or `CORL_DIR`; the harness reports whether that file is byte for byte the
pinned one). One "update" is one call of `trainer.train(batch)`: exactly what CORL's `train()`
loop calls once per gradient step (policy loss and temperature loss from the policy at s, the
TD target with a' ~ pi(s') and the twin target critics, the CQL regulariser, then Adam steps of
the temperature, the actor and both critics, the Polyak update of the target critics, and the
24 `.item()` calls of its log dict), minus `replay_buffer.sample`, `wandb.log` and evaluation
around it. The batch is the list of five float32 tensors (states, actions, rewards (B, 1), next
states, dones (B, 1)) that CORL's ReplayBuffer hands out, built once from d3rlpy_cql.py's random
arrays; on the CPU CORL's `b.to(device)` is a no-op.

Built as CORL's `train()` builds it (its `TrainConfig` defaults, `FullyConnectedQFunction` twice,
`TanhGaussianPolicy` with `max_action` 1, one Adam per network, `ContinuousCQL(**kwargs)` with
`target_entropy = -|A|`), with these settings changed to match d3rlpy_cql.py / stride's
`CqlConfig::paper` (none changes the work of an update): batch 256, discount 0.99,
`cql_n_actions=10` (CORL's default too), `cql_alpha=5.0` (TrainConfig: 10; d3rlpy and stride:
weight 5), `policy_lr=1e-4` (TrainConfig: 3e-5; d3rlpy's actor and temperature: 1e-4; CORL's
temperature uses the policy rate), `qf_lr=3e-4` (CORL's default), `device="cpu"`.

Hidden layers: CORL's classes hard-code 256 units, the policy with three hidden layers and the
critics with `q_n_hidden_layers` (default 3; `train()` passes it to critic 1 only, critic 2
always gets 3). Here both critics get `len(hidden)` layers and, where a width is not 256, the
harness swaps each network's `nn.Sequential` for the same Linear/ReLU stack at the requested
widths, initialised by CORL's `init_module_weights` as its constructors do (orthogonal for the
critics, `orthogonal_init=True`; the policy's constructor ignores that flag). The forward code
stays CORL's. `--sizes 256-256-256` times CORL's own default networks unmodified.

Where it differs from d3rlpy_cql.py's update (settings CORL has no option for, or that would
add work d3rlpy does not do):
- No Lagrange (CORL's `cql_lagrange=False` default; the paper's MuJoCo CQL(H) and stride use a
  fixed weight). d3rlpy's row tunes alpha' by dual descent on the detached regulariser, one
  scalar backward. CORL's Lagrange branch (`--lagrange`, with `cql_target_action_gap=10` as
  d3rlpy's threshold) backpropagates alpha''s loss through both critics' CQL graph
  (`retain_graph=True`), a second backward through the critics per update.
- Target action sampled, a' ~ pi(s') (as stride); d3rlpy uses the mean tanh(mu(s')).
  Neither adds the entropy term (`backup_entropy=False`).
- The CQL sets are the same as d3rlpy's (10 uniform, 10 pi(s), 10 pi(s') actions, evaluated
  at s_t, importance-sampled logsumexp), but CORL reuses the TD prediction Q(s, a) as the data
  term: 256 + 3 * 2560 = 7936 critic rows with gradient per critic (d3rlpy 8192).
- Order: CORL computes every loss before any step (as stride); d3rlpy steps the critics first.
- Policy head: log-std = learned multiplier * h + learned offset (1, -1), clamped to [-20, 2]
  (as stride); d3rlpy has a plain linear head.
- Initialisation: orthogonal critics, last layers scaled by 1e-2; d3rlpy: PyTorch defaults.
- The batch is already tensors (CORL's replay buffer stores tensors); d3rlpy converts its numpy
  mini-batch on every update.

d4rl is not installed: cql.py imports it at the top, but only `train()`'s dataset loading
(`d4rl.qlearning_dataset`) uses it, and d4rl 1.1 (PyPI) requires mujoco-py, whose import needs
the MuJoCo 2.1 binaries in ~/.mujoco/mujoco210, which no package index has (and gym<0.25, where
CORL's other imports run on gym 0.26.2). An empty module stands in for it (see `load_corl`).
gym, pyrallis and wandb are installed (setup_corl.sh) and imported for real.

Run: bench/peers/.venv-corl/bin/python bench/peers/corl_cql.py --corl-dir ~/src/CORL --seconds 5
"""

from __future__ import annotations

import importlib.util
import json
import os
import platform
import sys
import threading
import types
from pathlib import Path
from typing import Any

import peer_bench
from peer_bench import Shape

PINNED_COMMIT = "eeeeef2671235fcce3a3eb255576a207d78840e6"
CQL_FILE = "algorithms/offline/cql.py"
PINNED_SHA256 = {CQL_FILE: "93add02f7e2b32b4ad00f2076a475b5bc143d487274e20076d99ff27a4bda396"}
# The width CORL's TanhGaussianPolicy and FullyConnectedQFunction hard-code, and its policy depth.
CORL_WIDTH = 256
CORL_POLICY_HIDDEN = (256, 256, 256)


def build_parser() -> Any:
    p = peer_bench.build_parser(
        (__doc__ or "").splitlines()[0],
        threads_help="torch.set_num_threads (default 2, as stride)",
        source_option="--corl-dir",
        source_env="CORL_DIR",
        source_help=f"checkout of corl-team/CORL at {PINNED_COMMIT[:7]}, holding {CQL_FILE}",
    )
    p.add_argument(
        "--lagrange",
        action="store_true",
        help="CORL's cql_lagrange=True branch (cql_target_action_gap 10, as d3rlpy's alpha_threshold); "
        "default off, as CORL, the paper and stride",
    )
    return p


def corl_settings(hidden: tuple[int, ...], lagrange: bool, seed: int) -> dict[str, Any]:
    """The `TrainConfig` fields set here; every other field keeps CORL's default."""
    settings: dict[str, Any] = {
        "device": "cpu",
        "seed": seed,
        "batch_size": peer_bench.BATCH,
        "discount": peer_bench.DISCOUNT,
        "cql_n_actions": peer_bench.N_ACTION_SAMPLES,
        "cql_alpha": 5.0,
        "policy_lr": 1e-4,
        "qf_lr": 3e-4,
        "cql_lagrange": lagrange,
        "q_n_hidden_layers": len(hidden),
    }
    if lagrange:
        settings["cql_target_action_gap"] = 10.0
    return settings


def load_corl(corl_dir: Path) -> tuple[types.ModuleType, list[str]]:
    """Imports CORL's cql.py from the source tree; returns it and the names stubbed for it."""
    stubbed = []
    # d4rl: imported at the top of cql.py, used only by its train() entry point to load a D4RL
    # dataset (d4rl.qlearning_dataset), never by ContinuousCQL.train. It cannot be installed
    # here: d4rl 1.1 requires mujoco-py, whose import needs MuJoCo 2.1 binaries
    # (~/.mujoco/mujoco210) from outside any package index. An empty module satisfies the import.
    if importlib.util.find_spec("d4rl") is None:
        sys.modules["d4rl"] = types.ModuleType("d4rl")
        stubbed.append("d4rl")
    path = corl_dir / CQL_FILE
    spec = importlib.util.spec_from_file_location("corl_offline_cql", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses looks the module up while building TrainConfig
    spec.loader.exec_module(module)
    return module, stubbed


def _stack(nn: Any, n_in: int, hidden: tuple[int, ...], n_out: int) -> Any:
    """CORL's layer pattern (Linear, ReLU, ..., Linear) at the given widths."""
    layers: list[Any] = []
    for width in hidden:
        layers += [nn.Linear(n_in, width), nn.ReLU()]
        n_in = width
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


def build_trainer(
    cql: types.ModuleType, shape: Shape, hidden: tuple[int, ...], seed: int, lagrange: bool
) -> tuple[Any, dict[str, Any], dict[str, str], dict[str, int]]:
    """CORL's train() from `# Set seeds` to `ContinuousCQL(**kwargs)`, at these shapes."""
    import torch
    from torch import nn

    config = cql.TrainConfig(**corl_settings(hidden, lagrange, seed))
    state_dim, action_dim, max_action = shape.obs, shape.act, 1.0
    cql.set_seed(config.seed)

    networks = {}
    critics = []
    for _ in range(2):
        critic = cql.FullyConnectedQFunction(state_dim, action_dim, config.orthogonal_init, config.q_n_hidden_layers)
        if any(w != CORL_WIDTH for w in hidden):
            critic.network = _stack(nn, state_dim + action_dim, hidden, 1)
            cql.init_module_weights(critic.network, config.orthogonal_init)
        critics.append(critic.to(config.device))
    networks["critics"] = "CORL FullyConnectedQFunction" + (
        "" if all(w == CORL_WIDTH for w in hidden) else f", network rebuilt {peer_bench.hidden_label(hidden)}"
    )
    critic_1, critic_2 = critics
    critic_1_optimizer = torch.optim.Adam(list(critic_1.parameters()), config.qf_lr)
    critic_2_optimizer = torch.optim.Adam(list(critic_2.parameters()), config.qf_lr)

    actor = cql.TanhGaussianPolicy(
        state_dim,
        action_dim,
        max_action,
        log_std_multiplier=config.policy_log_std_multiplier,
        orthogonal_init=config.orthogonal_init,
    )
    if hidden != CORL_POLICY_HIDDEN:
        actor.base_network = _stack(nn, state_dim, hidden, 2 * action_dim)
        cql.init_module_weights(actor.base_network)  # as TanhGaussianPolicy.__init__ calls it
    networks["actor"] = "CORL TanhGaussianPolicy" + (
        "" if hidden == CORL_POLICY_HIDDEN else f", base_network rebuilt {peer_bench.hidden_label(hidden)}"
    )
    actor = actor.to(config.device)
    actor_optimizer = torch.optim.Adam(actor.parameters(), config.policy_lr)

    kwargs = {
        "critic_1": critic_1,
        "critic_2": critic_2,
        "critic_1_optimizer": critic_1_optimizer,
        "critic_2_optimizer": critic_2_optimizer,
        "actor": actor,
        "actor_optimizer": actor_optimizer,
        "discount": config.discount,
        "soft_target_update_rate": config.soft_target_update_rate,
        "device": config.device,
        # CQL
        "target_entropy": -float(action_dim),
        "alpha_multiplier": config.alpha_multiplier,
        "use_automatic_entropy_tuning": config.use_automatic_entropy_tuning,
        "backup_entropy": config.backup_entropy,
        "policy_lr": config.policy_lr,
        "qf_lr": config.qf_lr,
        "bc_steps": config.bc_steps,
        "target_update_period": config.target_update_period,
        "cql_n_actions": config.cql_n_actions,
        "cql_importance_sample": config.cql_importance_sample,
        "cql_lagrange": config.cql_lagrange,
        "cql_target_action_gap": config.cql_target_action_gap,
        "cql_temp": config.cql_temp,
        "cql_alpha": config.cql_alpha,
        "cql_max_target_backup": config.cql_max_target_backup,
        "cql_clip_diff_min": config.cql_clip_diff_min,
        "cql_clip_diff_max": config.cql_clip_diff_max,
    }
    trainer = cql.ContinuousCQL(**kwargs)

    n_actor = sum(p.numel() for p in actor.parameters())
    n_critic = sum(p.numel() for c in critics for p in c.parameters())
    # Two Scalars (log-std multiplier and offset) beside the policy's layers.
    want_actor = peer_bench.mlp_params(state_dim, hidden, 2 * action_dim) + 2
    want_critic = 2 * peer_bench.mlp_params(state_dim + action_dim, hidden, 1)
    if (n_actor, n_critic) != (want_actor, want_critic):
        raise RuntimeError(f"networks are not {hidden}: {n_actor} / {n_critic} parameters")
    # Without wandb's run name (it holds a uuid), project and group.
    config_used = peer_bench.json_safe({k: v for k, v in vars(config).items() if k not in ("name", "project", "group")})
    params = {"policy": n_actor, "critics": n_critic, "critic_count": len(critics)}
    return trainer, config_used, networks, params


def batch_tensors(arrays: dict[str, Any]) -> list[Any]:
    """CORL's TensorBatch: [states, actions, rewards, next_states, dones], float32."""
    import torch

    keys = ("observations", "actions", "rewards", "next_observations", "terminals")
    return [torch.tensor(arrays[k], dtype=torch.float32) for k in keys]


def measure(
    cql: types.ModuleType,
    shape: Shape,
    hidden: tuple[int, ...],
    threads: int,
    seconds: float,
    windows: int,
    warmup: int,
    seed: int,
    lagrange: bool,
) -> dict[str, Any]:
    trainer, config_used, networks, params = build_trainer(cql, shape, hidden, seed, lagrange)
    batch = batch_tensors(peer_bench.uniform_batch(seed, shape.obs, shape.act))
    record, metrics = peer_bench.time_windows(
        lambda: trainer.train(batch),
        seconds=seconds,
        windows=windows,
        warmup=warmup,
        main_tid=threading.get_native_id(),
    )
    last, finite = peer_bench.finite_metrics(metrics or {})
    return {
        "obs_dim": shape.obs,
        "act_dim": shape.act,
        "hidden": list(hidden),
        "threads": threads,
        **record,
        "params": params,
        "networks": networks,
        "corl_config": config_used,
        "last_metrics": last,
        "finite": finite,
    }


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = peer_bench.parse_args(parser, argv)
    try:
        corl_dir = peer_bench.resolve_source_dir(
            args.corl_dir, option="--corl-dir", env_var="CORL_DIR", required=[CQL_FILE], what="corl-team/CORL"
        )
    except peer_bench.SourceDirError as e:
        parser.error(str(e))

    import numpy as np
    import torch

    torch.set_num_threads(args.threads)
    cql, stubbed = load_corl(corl_dir)
    source = peer_bench.source_info(corl_dir, PINNED_SHA256, PINNED_COMMIT)

    info = {
        "corl_commit": PINNED_COMMIT,
        "corl_source": source,
        "stubbed_modules": stubbed,
        "torch": torch.__version__,
        "torch_cuda_build": torch.version.cuda,  # None for a +cpu wheel
        "numpy": np.__version__,
        "gym": peer_bench.package_version("gym"),
        "pyrallis": peer_bench.package_version("pyrallis"),
        "wandb": peer_bench.package_version("wandb"),
        "python": platform.python_version(),
        "cpu_model": peer_bench.cpu_model(),
        "cpus_online": os.cpu_count(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "mkl": torch.backends.mkl.is_available(),
        "mkldnn": torch.backends.mkldnn.is_available(),
        "torch_threads": torch.get_num_threads(),
        "device": "cpu",
        "lagrange": args.lagrange,
        "loadavg": os.getloadavg(),
    }
    label = f"CORL {PINNED_COMMIT[:7]} torch {info['torch']}"
    print(
        f"machine: {info['cpus_online']} CPUs ({info['cpu_model']}); torch CPU capability {info['cpu_capability']}; "
        f"MKL {info['mkl']}, oneDNN {info['mkldnn']}; load average {info['loadavg'][0]:.2f}",
        flush=True,
    )
    print(
        f"CORL {PINNED_COMMIT[:7]} ContinuousCQL.train from {corl_dir / CQL_FILE}"
        f"{'' if source['files_match_pinned'] else ' (WARNING: differs from the pinned commit)'}; "
        f"torch {info['torch']} (CUDA build: {info['torch_cuda_build']}, running on CPU), numpy {info['numpy']}, "
        f"python {info['python']}, torch threads {info['torch_threads']}; "
        f"Lagrange {'on' if args.lagrange else 'off'}; stubbed: {', '.join(stubbed) or 'none'}",
        flush=True,
    )
    peer_bench.print_header(args, info["loadavg"][0], "Multi-threaded torch (OpenMP)")

    results = []
    for shape in args.shapes:
        for hidden in args.sizes:
            r = measure(
                cql, shape, hidden, args.threads, args.seconds, args.windows, args.warmup, args.seed, args.lagrange
            )
            results.append(r)
            peer_bench.print_result(label, shape, hidden, args.threads, r)

    print(json.dumps({"bench": "corl_cql", **info, "results": results}))
    return 0 if all(r["finite"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
