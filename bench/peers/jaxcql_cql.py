"""JaxCQL's ConservativeSAC timed on the shapes of `stride bench learner`, beside d3rlpy_cql.py.

young-geng/JaxCQL is the JAX CQL(H) that the paper's code derives from. The code timed is its
own: `ConservativeSAC.train(batch)` from `JaxCQL/conservative_sac.py` at commit
bac4299194bd6ae2bc7db9034fd1a31ac43a30d7 (the source tree comes from `--jaxcql-dir` or
`JAXCQL_DIR`; the harness reports whether `conservative_sac.py`, `model.py` and `jax_utils.py`
are byte for byte the pinned ones). One "update" is one call of `sac.train(batch)` followed by
`jax.block_until_ready` on its metrics, its new train states and its new target parameters:
what `conservative_sac_main.py` calls once per gradient step (`next_rng()`, then the jitted
`_train_step`: the policy, temperature and both critics' losses with CQL(H), their gradients,
Adam steps and the Polyak update of the target critics), minus `subsample_batch`/`batch_to_jax`
and logging around it. The batch is the dict of device arrays that `batch_to_jax` makes
(rewards and dones of shape (B,)), built once from d3rlpy_cql.py's random arrays, actions
clipped to +-0.999 as its main does (a no-op on this data). Each harness run jit-compiles in
its warm-up, three times per size with jax 0.10.2 (the initial train state holds the Scalars
and step counters as Python numbers, the second weak-typed Adam moments of the Scalars; from
the third call the types are fixed), and the record says how many compiles happened during
the timed windows (expected 0; warned otherwise).

Built as `conservative_sac_main.py` builds it: `set_random_seed(seed)`,
`TanhGaussianPolicy(obs, act, arch, orthogonal_init=False, log_std_multiplier=1.0,
log_std_offset=-1.0)`, `FullyConnectedQFunction(obs, act, arch, False)`, `ConservativeSAC` with
`get_default_config()` updated by main's `target_entropy = -|A|` and, to match d3rlpy_cql.py /
stride's `CqlConfig::paper` (no change to the work of an update), `policy_lr=1e-4` (default
3e-4; d3rlpy's actor and temperature: 1e-4; JaxCQL's temperature uses the policy rate). The
hidden layers are JaxCQL's own `arch` option, "h-h" for both networks. Its defaults already are
d3rlpy's / stride's: discount 0.99, `cql_n_actions=10`, importance sampling, `cql_temp=1`,
`cql_min_q_weight=5`, `qf_lr=3e-4`, Adam, tau 5e-3, a learned temperature.

Where it differs from d3rlpy_cql.py's update:
- No Lagrange (JaxCQL's default, the paper's MuJoCo CQL(H), stride). d3rlpy's row tunes alpha'
  (one scalar backward). JaxCQL's `cql_lagrange` branch cannot run on the pinned jax: it calls
  `jnp.clip(..., a_min=, a_max=)`, keywords jax 0.10 no longer accepts.
- Target action sampled, a' ~ pi(s') (as stride); d3rlpy uses the mean. No entropy in the
  target on either side.
- The CQL sets are d3rlpy's (10 uniform, 10 pi(s), 10 pi(s') actions at s_t, importance
  sampled); the TD prediction Q(s, a) doubles as the data term (7936 critic rows per critic).
- Gradients: `value_and_multi_grad` takes one `jax.value_and_grad` of the whole loss function
  per trained part (policy, qf1, qf2, log_alpha); each traces the loss function anew and draws
  fresh random numbers (JaxCQL's stateful `JaxRNG` advances at trace time), so the jitted step
  holds four forward passes (each pruned by XLA to what its own gradient needs) that cannot share
  their sampled actions; d3rlpy runs each network's forward once per loss.
- Order: every loss from the parameters before the step (as stride); d3rlpy steps the critics
  first. Policy head: learned log-std multiplier and offset (1, -1), clamped to [-20, 2], as
  stride. Initialisation: flax defaults, last layers variance-scaled by 1e-2.
- The batch is already on the device; d3rlpy converts its numpy mini-batch on every update.

Threads (`--threads N`), set before jax is imported: `PJRT_NPROC=N`, the size of the XLA CPU
client's intra-op thread pool (its `tf_XLAEigen` threads, which run the compiled step); for N = 1
also `--xla_cpu_multi_thread_eigen=false` in XLA_FLAGS. Measured with jax 0.10.2 on 2 CPUs:
without PJRT_NPROC two pool threads share the work, with PJRT_NPROC=1 one does, and
`--xla_cpu_multi_thread_eigen=false` alone still leaves two. No CPU affinity is set. Each run
prints the threads that used CPU in the windows (from /proc/self/task) to check it.
`JAX_PLATFORMS=cpu`.

Run: bench/peers/.venv-jaxcql/bin/python bench/peers/jaxcql_cql.py --jaxcql-dir ~/src/JaxCQL --seconds 5
"""

from __future__ import annotations

import json
import os
import platform
import sys
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import peer_bench
from peer_bench import Shape

PINNED_COMMIT = "bac4299194bd6ae2bc7db9034fd1a31ac43a30d7"
PINNED_SHA256 = {
    "JaxCQL/conservative_sac.py": "c3df2680a9c8d5fcb254eef38fefcfbcd902d28f32b8dfdc94518ff9987a4f63",
    "JaxCQL/model.py": "34dd3f8827ecce35f678a272f46559f630d1b36d620b53d06ad89b5661c66bdc",
    "JaxCQL/jax_utils.py": "0abb9e9ea3a22b4136df5a411befdedfd32e7198ba0ad8f8aa81b3281a9704d0",
}
EIGEN_FLAG = "--xla_cpu_multi_thread_eigen"
# conservative_sac_main.py's defaults for what it passes to the networks and the data.
CLIP_ACTION = 0.999


def build_parser() -> Any:
    return peer_bench.build_parser(
        (__doc__ or "").splitlines()[0],
        threads_help="XLA CPU threads: PJRT_NPROC, and --xla_cpu_multi_thread_eigen=false for 1 (default 2, as stride)",
        source_option="--jaxcql-dir",
        source_env="JAXCQL_DIR",
        source_help=f"checkout of young-geng/JaxCQL at {PINNED_COMMIT[:7]}, holding JaxCQL/conservative_sac.py",
    )


def thread_environment(threads: int, environ: Mapping[str, str]) -> dict[str, str | None]:
    """The variables to set before jax is imported (None: unset). Keeps other XLA_FLAGS."""
    flags = [f for f in environ.get("XLA_FLAGS", "").split() if not f.startswith(EIGEN_FLAG)]
    if threads == 1:
        flags.append(f"{EIGEN_FLAG}=false")
    return {"PJRT_NPROC": str(threads), "XLA_FLAGS": " ".join(flags) or None, "JAX_PLATFORMS": "cpu"}


def jaxcql_settings(act: int) -> dict[str, Any]:
    """Updates to `ConservativeSAC.get_default_config()` (the others keep JaxCQL's defaults;
    the listed defaults are restated so the record shows them)."""
    return {
        "discount": peer_bench.DISCOUNT,
        "cql_n_actions": peer_bench.N_ACTION_SAMPLES,
        "cql_lagrange": False,
        "cql_min_q_weight": 5.0,
        "policy_lr": 1e-4,
        "qf_lr": 3e-4,
        "target_entropy": -float(act),
    }


def jax_batch(arrays: Mapping[str, Any]) -> dict[str, Any]:
    """The dict `subsample_batch` returns (rewards and dones 1-D), as main shapes the data."""
    import numpy as np

    return {
        "observations": arrays["observations"],
        "actions": np.clip(arrays["actions"], -CLIP_ACTION, CLIP_ACTION),
        "rewards": arrays["rewards"][:, 0],
        "next_observations": arrays["next_observations"],
        "dones": arrays["terminals"][:, 0],
    }


def measure(
    mods: dict[str, Any],
    shape: Shape,
    hidden: tuple[int, ...],
    threads: int,
    seconds: float,
    windows: int,
    warmup: int,
    seed: int,
) -> dict[str, Any]:
    jax = mods["jax"]
    arch = peer_bench.hidden_label(hidden)
    mods["set_random_seed"](seed)
    policy = mods["TanhGaussianPolicy"](shape.obs, shape.act, arch, False, 1.0, -1.0)
    qf = mods["FullyConnectedQFunction"](shape.obs, shape.act, arch, False)
    config = mods["ConservativeSAC"].get_default_config()
    config.update(jaxcql_settings(shape.act))
    sac = mods["ConservativeSAC"](config, policy, qf)
    batch = mods["batch_to_jax"](jax_batch(peer_bench.uniform_batch(seed, shape.obs, shape.act)))

    def step() -> Any:
        metrics = sac.train(batch)
        jax.block_until_ready((metrics, sac.train_states, sac._target_qf_params))
        return metrics

    # The jitted step's cache: one entry per compile (JaxCQL's _train_step is jitted with
    # `self` static, so the entries are this trainer's and any earlier one's).
    cache_size = getattr(type(sac)._train_step, "_cache_size", None)
    compiles: dict[str, int | None] = {"after_warmup": None, "after_windows": None}

    def after_warmup() -> None:
        compiles["after_warmup"] = cache_size() if cache_size else None

    record, metrics = peer_bench.time_windows(
        step,
        seconds=seconds,
        windows=windows,
        warmup=warmup,
        main_tid=threading.get_native_id(),
        after_warmup=after_warmup,
    )
    compiles["after_windows"] = cache_size() if cache_size else None
    before, after = compiles["after_warmup"], compiles["after_windows"]
    new = after - before if before is not None and after is not None else None

    def count(tree: Any) -> int:
        return int(sum(leaf.size if hasattr(leaf, "size") else 1 for leaf in jax.tree_util.tree_leaves(tree)))

    params = sac.train_params
    n_policy, n_qf = count(params["policy"]), count(params["qf1"]) + count(params["qf2"])
    # Two Scalars (log-std multiplier and offset) beside the policy's layers.
    want = (
        peer_bench.mlp_params(shape.obs, hidden, 2 * shape.act) + 2,
        2 * peer_bench.mlp_params(shape.obs + shape.act, hidden, 1),
    )
    if (n_policy, n_qf) != want:
        raise RuntimeError(f"networks are not {arch}: {n_policy} / {n_qf} parameters, want {want}")
    last, finite = peer_bench.finite_metrics(metrics or {})
    return {
        "obs_dim": shape.obs,
        "act_dim": shape.act,
        "hidden": list(hidden),
        "threads": threads,
        **record,
        "jit_cache_entries": compiles,
        "compiles_during_windows": new,
        "params": {"policy": n_policy, "critics": n_qf, "critic_count": 2},
        "jaxcql_config": peer_bench.json_safe(config.to_dict()),
        "last_metrics": last,
        "finite": finite,
    }


def import_jaxcql(jaxcql_dir: Path) -> dict[str, Any]:
    """jax and JaxCQL's modules, imported from the source tree (after the thread environment)."""
    sys.path.insert(0, str(jaxcql_dir))
    import jax
    import JaxCQL
    from JaxCQL.conservative_sac import ConservativeSAC
    from JaxCQL.jax_utils import batch_to_jax
    from JaxCQL.model import FullyConnectedQFunction, TanhGaussianPolicy
    from mlxu.jax_utils import set_random_seed

    where = Path(JaxCQL.__file__).resolve().parent
    if where != (jaxcql_dir / "JaxCQL").resolve():
        raise ImportError(f"JaxCQL was imported from {where}, not from {jaxcql_dir}")
    return {
        "jax": jax,
        "set_random_seed": set_random_seed,
        "ConservativeSAC": ConservativeSAC,
        "batch_to_jax": batch_to_jax,
        "FullyConnectedQFunction": FullyConnectedQFunction,
        "TanhGaussianPolicy": TanhGaussianPolicy,
    }


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = peer_bench.parse_args(parser, argv)
    try:
        jaxcql_dir = peer_bench.resolve_source_dir(
            args.jaxcql_dir,
            option="--jaxcql-dir",
            env_var="JAXCQL_DIR",
            required=list(PINNED_SHA256),
            what="young-geng/JaxCQL",
        )
    except peer_bench.SourceDirError as e:
        parser.error(str(e))

    env = thread_environment(args.threads, os.environ)
    for key, value in env.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
    if "jax" in sys.modules:
        raise RuntimeError("jax was imported before its thread settings were made")
    mods = import_jaxcql(jaxcql_dir)
    jax = mods["jax"]
    source = peer_bench.source_info(jaxcql_dir, PINNED_SHA256, PINNED_COMMIT)

    packages = ["jax", "jaxlib", "flax", "optax", "distrax", "chex", "ml-collections", "mlxu", "tfp-nightly", "numpy"]
    info = {
        "jaxcql_commit": PINNED_COMMIT,
        "jaxcql_source": source,
        "versions": {name: peer_bench.package_version(name) for name in packages},
        "jax": jax.__version__,
        "python": platform.python_version(),
        "cpu_model": peer_bench.cpu_model(),
        "cpus_online": os.cpu_count(),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "thread_environment": env,
        "device": "cpu",
        "loadavg": os.getloadavg(),
    }
    label = f"JaxCQL {PINNED_COMMIT[:7]} jax {info['jax']}"
    print(
        f"machine: {info['cpus_online']} CPUs ({info['cpu_model']}); jax backend {info['backend']}, "
        f"{len(info['devices'])} device(s); load average {info['loadavg'][0]:.2f}",
        flush=True,
    )
    v = info["versions"]
    print(
        f"JaxCQL {PINNED_COMMIT[:7]} ConservativeSAC.train from {jaxcql_dir / 'JaxCQL'}"
        f"{'' if source['files_match_pinned'] else ' (WARNING: differs from the pinned commit)'}; "
        f"jax {v['jax']}, jaxlib {v['jaxlib']}, flax {v['flax']}, optax {v['optax']}, distrax {v['distrax']}, "
        f"mlxu {v['mlxu']}, numpy {v['numpy']}, python {info['python']}; "
        f"PJRT_NPROC={env['PJRT_NPROC']} XLA_FLAGS={env['XLA_FLAGS'] or ''!r}",
        flush=True,
    )
    peer_bench.print_header(args, info["loadavg"][0], "XLA's CPU thread pool")

    results = []
    for shape in args.shapes:
        for hidden in args.sizes:
            r = measure(mods, shape, hidden, args.threads, args.seconds, args.windows, args.warmup, args.seed)
            results.append(r)
            peer_bench.print_result(label, shape, hidden, args.threads, r)
            if r["compiles_during_windows"]:
                print(
                    f"WARNING: {r['compiles_during_windows']} jit compile(s) inside the timed windows at "
                    f"{peer_bench.hidden_label(hidden)}; raise --warmup",
                    file=sys.stderr,
                )

    print(json.dumps({"bench": "jaxcql_cql", **info, "results": results}))
    return 0 if all(r["finite"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
