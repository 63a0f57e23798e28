"""offline_peers.py: stride MCAP files read back into the replay's episodes, exactly;
a short CQL + BC run end to end on recorded door-open steps; the evaluation loop
equal to stride_actor's own episode loop.

Run: bench/peers/.venv/bin/python -m pytest bench/peers/tests -q
"""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.records import Chunk as McapChunk
from mcap.stream_reader import StreamReader

import offline_peers
from chunks import C, episode_chunks, write

REPO = Path(__file__).resolve().parents[3]
OD, AD = 3, 2
FINE, COARSE = 0.0125, 0.025


def ramp(steps: int, dim: int, base: float) -> np.ndarray:
    """Distinct, recognisable values: base + 0.01 · (row · dim + col)."""
    return (base + 0.01 * np.arange(steps * dim, dtype=np.float32).reshape(steps, dim)).astype(np.float32)


def rewards(steps: int, base: float) -> np.ndarray:
    return (base + np.arange(steps, dtype=np.float32)).astype(np.float32)


def ep(
    actor: int,
    seq: int,
    episode: int,
    first: int,
    steps: int,
    base: float,
    dt: float = FINE,
    start: bool = False,
    end: str | None = None,
) -> C:
    """One chunk of `steps` steps; `end` is None, 'terminal' or 'truncated'."""
    return C(
        actor,
        seq,
        episode,
        first,
        ramp(steps, OD, base),
        ramp(steps, AD, -base),
        rewards(steps, base),
        dt=dt,
        start=start,
        terminal=end == "terminal",
        truncated=end == "truncated",
        final_obs=np.full(OD, base + 99, np.float32) if end else None,
    )


def cut_inside_last_chunk(path: Path) -> None:
    """Truncates a file in the middle of its last MCAP chunk record (a killed recorder)."""
    data = path.read_bytes()
    stream = io.BytesIO(data)
    spans, last = [], 8  # after the magic
    for record in StreamReader(stream, emit_chunks=True).records:
        if isinstance(record, McapChunk):
            spans.append((last, stream.tell()))
        last = stream.tell()
    start, end = spans[-1]
    path.write_bytes(data[: (start + end) // 2])


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """Three segments, two recordings: duplicates, a gap filled late, an episode over
    two segments, a terminal, an open episode's end in the next file, a refused chunk,
    and a segment cut short."""
    d = tmp_path / "data"
    write(
        d / "run-a-00000.mcap",
        [
            # actor 0, episode 0: 10 steps in chunks of 4, 4, 2, time-limited
            ep(0, 0, 0, 0, 4, 1.0, start=True),
            ep(0, 1, 0, 4, 4, 2.0),
            ep(1, 0, 0, 0, 5, 10.0, dt=COARSE, start=True),
            ep(0, 2, 0, 8, 2, 3.0, end="truncated"),
            ep(0, 1, 0, 4, 4, 2.0),  # re-sent after a receipt was lost: a duplicate
            # actor 0, episode 1: 3 steps, terminal
            ep(0, 3, 1, 0, 3, 4.0, start=True, end="terminal"),
            # actor 1 at the coarse δt: sequence 1 comes after 2 (a gap, then its fill)
            ep(1, 2, 0, 10, 5, 12.0, dt=COARSE, end="truncated"),
            ep(1, 1, 0, 5, 5, 11.0, dt=COARSE),
            # actor 0, episode 2 starts here and ends in the next segment
            ep(0, 4, 2, 0, 4, 5.0, start=True),
            # a NaN reward: refused by name, nothing stored
            C(5, 0, 0, 0, ramp(2, OD, 0), ramp(2, AD, 0), np.array([0, np.nan], np.float32), start=True),
        ],
    )
    write(d / "run-a-00001.mcap", [ep(0, 5, 2, 4, 2, 6.0, end="truncated")])
    # Another recording: its actor 0 is another actor (sequences per recording).
    damaged = write(
        d / "run-b-00000.mcap",
        [ep(0, 0, 0, 0, 4, 7.0, start=True, end="truncated"), ep(0, 1, 1, 0, 4, 8.0, start=True, end="truncated")],
        run_id="run-b",
        chunk_size=1,  # one MCAP chunk per message
    )
    cut_inside_last_chunk(damaged)
    return d


def test_chunks_become_the_replays_episodes(dataset: Path) -> None:
    store, stats, files = offline_peers.load([str(dataset / "*.mcap")])
    assert [f.name for f in files] == ["run-a-00000.mcap", "run-a-00001.mcap", "run-b-00000.mcap"]
    assert (stats.files, stats.chunks, stats.damaged_files, stats.undecodable) == (3, 12, 1, 0)
    assert (store.accepted_chunks, store.duplicate_chunks, dict(store.rejected)) == (10, 1, {"reward:non_finite": 1})
    fine = store.tables[("door-open", int(np.float64(FINE).view(np.uint64)))]
    coarse = store.tables[("door-open", int(np.float64(COARSE).view(np.uint64)))]
    assert fine.topic == "/stride/door-open/dt_0.0125"

    eps = list(fine.episodes.values())
    assert [(e.actor_id, e.episode_id, e.steps, e.end) for e in eps] == [
        (0, 0, 10, "truncated"),
        (0, 1, 3, "terminal"),
        (0, 2, 6, "truncated"),  # its last chunk came in the next segment
        (0, 0, 4, "truncated"),  # run-b's actor 0; its second episode was in the cut chunk
    ]
    assert fine.transitions == 10 + 3 + 6 + 4
    t = offline_peers.table_transitions(fine)
    np.testing.assert_array_equal(
        t.reward,
        np.concatenate(
            [rewards(4, 1), rewards(4, 2), rewards(2, 3), rewards(3, 4), rewards(4, 5), rewards(2, 6), rewards(4, 7)]
        ),
    )
    terminal = np.zeros(23, np.float32)
    terminal[12] = 1.0  # the last step of the terminal episode only
    np.testing.assert_array_equal(t.terminal, terminal)
    # Next states run on inside an episode and end at its final_obs.
    np.testing.assert_array_equal(t.next_obs[0], ramp(4, OD, 1.0)[1])
    np.testing.assert_array_equal(t.next_obs[3], ramp(4, OD, 2.0)[0])
    np.testing.assert_array_equal(t.next_obs[9], np.full(OD, 3.0 + 99))
    np.testing.assert_array_equal(t.next_obs[12], np.full(OD, 4.0 + 99))
    np.testing.assert_array_equal(t.act[10:13], ramp(3, AD, -4.0))

    # The gap: the first piece is cut at its last stored state (its last action has no
    # next state), the late chunk is a piece of its own, also cut.
    pieces = list(coarse.episodes.values())
    assert [(e.first_step, e.steps, e.end) for e in pieces] == [
        (0, 4, "truncated"),
        (10, 5, "truncated"),
        (5, 4, "truncated"),
    ]
    assert coarse.transitions == 13
    c = offline_peers.table_transitions(coarse)
    np.testing.assert_array_equal(c.reward, np.concatenate([rewards(4, 10), rewards(5, 12), rewards(4, 11)]))
    np.testing.assert_array_equal(c.next_obs[3], ramp(5, OD, 10.0)[4])
    assert not c.terminal.any()


def test_an_open_episode_keeps_its_stored_steps(tmp_path: Path) -> None:
    write(tmp_path / "a.mcap", [ep(0, 0, 0, 0, 4, 1.0, start=True), ep(0, 1, 0, 4, 3, 2.0)])
    store, _, _ = offline_peers.load([str(tmp_path / "*.mcap")])
    (table,) = store.tables.values()
    (e,) = table.episodes.values()
    assert (e.steps, e.end, e.transitions()) == (7, "open", 6)
    t = offline_peers.table_transitions(table)
    np.testing.assert_array_equal(t.next_obs[-1], ramp(3, OD, 2.0)[2])


def test_a_file_that_is_not_a_recording_is_refused(tmp_path: Path) -> None:
    (tmp_path / "x.mcap").write_bytes(b"not mcap")
    with pytest.raises(offline_peers.DatasetError, match="MCAP magic"):
        offline_peers.load([str(tmp_path / "x.mcap")])
    with pytest.raises(offline_peers.DatasetError, match="matches no file"):
        offline_peers.load([str(tmp_path / "nothing-*.mcap")])
    _, stats, _ = offline_peers.load([str(tmp_path / "x.mcap")], skip_bad=True)
    assert stats.skipped_files == 1


def test_sampler_splits_rows_equally_and_scales_actions(dataset: Path) -> None:
    store, _, _ = offline_peers.load([str(dataset / "*.mcap")])
    tables = sorted(store.tables.values(), key=lambda t: -t.dt)
    data = offline_peers.prepare(
        [offline_peers.table_transitions(t) for t in tables],
        reference_dt=COARSE,
        action_scale=2.0,
        reward_scale=10.0,
        reward_bias=-1.0,
        per_dt=True,
        dt_conditioning=False,
    )
    assert data.intervals == [1.0, 0.5]  # γ_δt = γ^(δt / coarsest δt)
    sampler = offline_peers.Sampler(data, batch_size=7, seed=0)
    for _ in range(20):
        assert sorted(sampler.rows()) == [3, 4]
    batch = sampler.sample()
    assert batch.observations.shape == (7, OD)
    assert batch.actions.shape == (7, AD)
    assert np.abs(batch.actions).max() <= offline_peers.ACTION_CLIP
    raw = np.concatenate([offline_peers.table_transitions(t).reward for t in tables])
    assert set(np.round(batch.rewards.ravel(), 4)) <= set(np.round(10 * raw - 1, 4))
    assert sorted(set(batch.intervals.ravel().tolist())) == [0.5, 1.0]


def stride_binary() -> Path | None:
    """The `stride` binary: $STRIDE_BIN (set by tests/tests/peers_package.rs, so
    these tests run rather than skip there), else one cargo built in this checkout."""
    if given := os.environ.get("STRIDE_BIN"):
        return Path(given)
    for profile in ("debug", "release"):
        exe = REPO / "target" / profile / "stride"
        if exe.is_file() and os.access(exe, os.X_OK):
            return exe
    return None


@pytest.mark.skipif(stride_binary() is None, reason="no target/*/stride binary (built by cargo)")
def test_counts_agree_with_stride_inspect(dataset: Path) -> None:
    exe = stride_binary()
    assert exe is not None
    out = subprocess.run(
        [str(exe), "inspect", str(dataset / "*.mcap")], capture_output=True, text=True, timeout=60, check=True
    ).stdout
    store, stats, _ = offline_peers.load([str(dataset / "*.mcap")])
    rejected = sum(store.rejected.values())
    assert f"{stats.files} file(s), {stats.chunks} chunk(s), {rejected} rejected, {stats.damaged_files} damaged" in out
    for table in store.tables.values():
        row = re.search(rf"^{re.escape(table.topic)}\s+\S+\s+(\d+)\s+(\d+)\s+(\d+)\s+(\S+)", out, re.M)
        assert row is not None, out
        counts = tuple(int(x) for x in row.groups()[:3])
        assert counts == (len(table.episodes), table.complete_episodes(), table.transitions), out
        returns = [e.undiscounted_return() for e in table.episodes.values() if e.end != "open"]
        assert float(row.group(4)) == pytest.approx(np.mean(returns), abs=5e-4), out


# --- end to end on door-open ------------------------------------------------------------

EPISODE_STEPS = 40


def record_door_open(path: Path, seed: int, episodes: int) -> float:
    """Real door-open steps of the noisy scripted expert at frame skip 5, recorded as a
    Python actor would (chunks of 16 steps); returns δt."""
    from metaworld.policies import SawyerDoorOpenV3Policy

    from stride_actor.actor import episode_seed
    from stride_actor.envs import make_env

    env = make_env("door-open", 5, seed, EPISODE_STEPS)
    expert, rng, chunks, seq = SawyerDoorOpenV3Policy(), np.random.default_rng(seed), [], 0
    for k in range(episodes):
        obs = env.reset(seed=episode_seed(seed, k))
        o, a, r = [], [], []
        for _ in range(EPISODE_STEPS):
            act = np.clip(expert.get_action(obs.copy()) + rng.normal(0, 0.3, 4), -1, 1).astype(np.float32)
            nxt, reward, _terminated, _info = env.step(act)
            o.append(obs)
            a.append(act)
            r.append(reward)
            obs = nxt
        chunks += episode_chunks(1, seq, k, np.stack(o), np.stack(a), np.array(r, np.float32), obs, 16, env.dt)
        seq = chunks[-1].sequence + 1
    write(path, chunks)
    return float(env.dt)


def experiment_toml(dt: float) -> str:
    return f"""dir = "experiments/tiny"
updates = 50
eval_every = 25
eval_episodes = 1

[replay]
capacity_per_table = 2000000

[learner]
hidden = [16, 16]
batch_size = 32
q_lr = 3e-4
policy_lr = 3e-4
cql_weight = 5.0
action_scale = 1.0
dt_conditioning = false

[learner.sampler]
gamma = 0.99

[[dataset.actors]]
actor_id = 1
seed = 8001
episodes = 2
env = {{ dt = {dt!r}, episode_steps = {EPISODE_STEPS} }}
python = {{ gym_id = "door-open", frame_skip = 5, noise_std = 0.3 }}
"""


def test_cql_and_bc_train_and_evaluate_end_to_end(tmp_path: Path) -> None:
    exp = tmp_path / "experiments" / "tiny"
    dt = record_door_open(exp / "dataset" / "data" / "run-00000.mcap", seed=8001, episodes=2)
    (exp / "experiment.toml").write_text(experiment_toml(dt))
    out = tmp_path / "result.json"
    result = offline_peers.run([str(exp / "dataset" / "data" / "*.mcap"), "--out", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(offline_peers.jsonable(result)))

    assert result["dataset"]["tables"][0]["transitions"] == 2 * EPISODE_STEPS
    s, src = result["settings"], result["setting_sources"]
    assert (s["hidden"], s["batch_size"], s["updates"], s["policy_lr"]) == ([16, 16], 32, 50, 3e-4)
    assert (src["hidden"], src["updates"], src["seed"]) == ("experiment.toml", "experiment.toml", "default")
    (spec,) = result["eval"]
    # stride's evaluator 0 of a unit: actor 1000, seed = the dataset actor's + 1000.
    assert (spec["gym_id"], spec["frame_skip"], spec["seed"], spec["episode_steps"]) == ("door-open", 5, 9001, 40)

    for name in ("cql", "bc"):
        a = result["algos"][name]
        assert a["losses_finite"], a["final_losses"]
        steps = [e["step"] for e in a["evaluations"]]
        assert steps == [0, 25, 50], "version 0, then every eval_every updates"
        # One evaluator per δt plays on: episodes 0, 1, 2 (its counter is never reset).
        firsts = [e["per_dt"][offline_peers.rust_float(dt)]["first_episode"] for e in a["evaluations"]]
        assert firsts == [0, 1, 2]
        for e in a["evaluations"]:
            v = e["per_dt"][offline_peers.rust_float(dt)]
            assert v["episodes"] == 1
            assert v["max_success"] in (0.0, 100.0)
            assert np.isfinite(v["mean_return"])
    cql = result["algos"]["cql"]
    assert {"critic_loss", "conservative_loss", "actor_loss"} <= set(cql["final_losses"])
    assert np.isfinite(cql["mean_q_on_data"][offline_peers.rust_float(dt)]["q1"])
    assert "loss" in result["algos"]["bc"]["final_losses"]
    assert "mean_q_on_data" not in result["algos"]["bc"]


def test_end_of_training_averages_the_last_five_evaluations() -> None:
    def point(step: int, success: float | None, ret: float) -> dict[str, Any]:
        return {"step": step, "per_dt": {"0.025": {"max_success": success, "mean_return": ret}}}

    evals = [point(1000 * i, 100.0 * (i % 2), 10.0 * i) for i in range(8)]
    got = offline_peers.end_of_training(evals)["0.025"]
    # Points 3..7: successes 100, 0, 100, 0, 100; returns 30..70.
    assert got == {"evaluations": 5, "max_success": 60.0, "mean_return": 50.0}
    short = offline_peers.end_of_training(evals[:2])["0.025"]
    assert short == {"evaluations": 2, "max_success": 50.0, "mean_return": 5.0}
    # One point without a success signal: no max success over the window.
    mixed = [*evals[:7], point(7000, None, 70.0)]
    assert offline_peers.end_of_training(mixed)["0.025"]["max_success"] is None
    assert offline_peers.end_of_training([]) == {}


class _Follow:
    """A deterministic learned behaviour for stride_actor's loop, backed by `act`."""

    version: int | None = 0
    step: int | None = 0

    def __init__(self, act: Any):
        self._act = act

    def begin_episode(self) -> bool:
        return True

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self._act(obs))


def test_evaluation_plays_stride_actors_own_episodes() -> None:
    from stride_actor.__main__ import NullPublisher
    from stride_actor.actor import ActorSettings, run_actor
    from stride_actor.envs import make_env

    settings = offline_peers.Settings(
        hidden=[16, 16], batch_size=32, updates=0, q_lr=3e-4, policy_lr=3e-4, alpha_lr=None, bc_warmup_updates=0,
        policy_mse_weight=0.0, cql_weight=5.0,
        gamma=0.99, seed=3, reward_scale=1.0, reward_bias=0.0, action_scale=1.0, discount_scaling="per_dt",
        dt_conditioning=False, eval_every=1, eval_episodes=2, threads=1, capacity_per_table=1000,
    )  # fmt: skip
    algo = offline_peers.make_algo("cql", settings, 39, 4)
    env = make_env("door-open", 10, 9000, 30)
    data = offline_peers.TrainData([], [], None, 1.0)
    spec = offline_peers.EvalSpec(env.dt, "door-open", 10, 9000, 30, {}, None, {})
    ours = offline_peers.Evaluator(spec).play(offline_peers.policy_fn(algo, data, env.dt), 3)
    theirs = run_actor(
        ActorSettings(
            actor_id=1000, env="door-open", frame_skip=10, seed=9000, episodes=3, episode_seconds=30 * env.dt
        ),
        env,
        _Follow(offline_peers.policy_fn(algo, data, env.dt)),
        NullPublisher(),
    )
    assert [e["return"] for e in ours] == [r.episode_return for r in theirs]
    assert [e["max_success"] for e in ours] == [r.max_success for r in theirs]
    assert [e["steps"] for e in ours] == [r.steps for r in theirs] == [30, 30, 30]


def test_bc_warmup_is_the_data_likelihood_with_the_entropy_term_then_sacs_loss() -> None:
    import dataclasses
    import math

    import torch
    from d3rlpy.models.torch import ActionOutput, Parameter, build_squashed_gaussian_distribution

    @dataclasses.dataclass(frozen=True)
    class Loss:
        actor_loss: torch.Tensor
        temp_loss: torch.Tensor

    class Modules:
        log_temp = Parameter(torch.full((1, 1), math.log(0.5)))

    class Impl:
        _modules = Modules()

        def inner_update(self, batch: Any, grad_step: int) -> dict[str, float]:
            torch.manual_seed(grad_step)
            loss = self.compute_actor_loss(batch, action)
            return {"actor_loss": float(loss.actor_loss), "temp_loss": float(loss.temp_loss)}

        def compute_actor_loss(self, batch: Any, action: Any) -> Loss:
            return Loss(actor_loss=torch.tensor(-7.0), temp_loss=torch.tensor(0.5))

    class Batch:
        actions = torch.tensor([[0.5, -0.5], [0.0, 0.9]])

    mu = torch.tensor([[0.3, -0.2], [0.1, 1.0]])
    action = ActionOutput(mu=mu, squashed_mu=torch.tanh(mu), logstd=torch.full((2, 2), -1.0))
    impl = Impl()
    offline_peers.with_bc_warmup(impl, 2)
    losses = [impl.inner_update(Batch(), step) for step in range(4)]

    def want(step: int) -> float:
        torch.manual_seed(step)
        dist = build_squashed_gaussian_distribution(action)
        _, log_prob = dist.sample_with_log_prob()
        # log π(a|s) of the data action by hand: N(atanh a; μ, σ) over 1 − a².
        u, std = torch.atanh(Batch.actions), math.exp(-1.0)
        data = (
            -0.5 * ((u - mu) / std) ** 2 - math.log(std) - 0.5 * math.log(2 * math.pi) - torch.log(1 - Batch.actions**2)
        )
        return float((0.5 * log_prob - data.sum(dim=-1, keepdim=True)).mean())

    assert [round(loss["actor_loss"], 5) for loss in losses] == [round(want(0), 5), round(want(1), 5), -7.0, -7.0]
    assert [loss["temp_loss"] for loss in losses] == [0.5] * 4, "the temperature trains throughout"

    # With the public code's mse term: SAC's loss plus w · mean((ã − a)²) after the warm-up.
    impl = Impl()
    offline_peers.with_bc_warmup(impl, 2, mse_weight=3.0)
    losses = [impl.inner_update(Batch(), step) for step in range(4)]

    def with_mse(step: int) -> float:
        torch.manual_seed(step)
        sampled, _ = build_squashed_gaussian_distribution(action).sample_with_log_prob()
        return -7.0 + 3.0 * float(((sampled - Batch.actions) ** 2).mean())

    assert [round(loss["actor_loss"], 5) for loss in losses[:2]] == [round(want(0), 5), round(want(1), 5)]
    assert [round(loss["actor_loss"], 5) for loss in losses[2:]] == [round(with_mse(2), 5), round(with_mse(3), 5)]
    assert all(loss["actor_loss"] > -7.0 for loss in losses[2:])


def test_help_lists_strides_setting_names() -> None:
    text = offline_peers.build_parser().format_help()
    for flag in ("--hidden", "--batch-size", "--updates", "--q-lr", "--policy-lr", "--cql-weight", "--gamma",
                 "--seed", "--reward-scale", "--reward-bias", "--eval-every", "--eval-seed", "--gym-id",
                 "--frame-skip", "--episode-steps", "--episode-seconds", "--bc-warmup-updates"):  # fmt: skip
        assert flag in text


def test_rust_float_prints_as_rust_display() -> None:
    assert [offline_peers.rust_float(x) for x in (0.0125, 0.025, 1.0, 1e-5, 0.1 + 0.2)] == [
        "0.0125",
        "0.025",
        "1",
        "0.00001",
        "0.30000000000000004",
    ]


@pytest.mark.parametrize("algo", ["cql", "bc"])
def test_a_peer_policy_in_strides_format_acts_as_the_peer(algo: str) -> None:
    """The exported file, read as stride reads it (``policy/src/format.rs``:
    ``x · kernel + bias``, ReLU between layers, action = scale · tanh(mean), the δt
    feature (δt − mean) / std appended), gives d3rlpy's own deterministic action."""
    from safetensors.numpy import load

    dts = [0.02, 0.01, 0.005]
    settings = offline_peers.Settings(
        [8, 8], 16, 1, 3e-4, 3e-4, None, 0, 0.0, 5.0, 0.99, 3, 1.0, 0.0, 2.0, "per_dt", True, 1, 1, 1, 1000
    )
    feature = {dt: float((dt - np.mean(dts)) / np.std(dts)) for dt in dts}
    data = offline_peers.TrainData([], [1.0] * 3, feature, 2.0)
    peer = offline_peers.make_algo(algo, settings, 3 + 1, 1)
    blob = offline_peers.stride_policy(peer, algo, data, 3, 1, 5)
    header_len = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8 : 8 + header_len])
    assert header["__metadata__"]["format"] == "stride-tanh-gaussian-v1"
    assert header["__metadata__"]["dt_values"] == "0.005,0.01,0.02"
    tensors = load(blob)
    layers = int(header["__metadata__"]["layers"])
    rng = np.random.default_rng(0)
    for dt in dts:
        obs = rng.normal(size=(5, 3)).astype(np.float32)
        mean_dt, std_dt = float(header["__metadata__"]["dt_mean"]), float(header["__metadata__"]["dt_std"])
        x = np.concatenate([obs, np.full((5, 1), (dt - mean_dt) / std_dt, np.float32)], axis=1)
        for i in range(layers):
            x = x @ tensors[f"policy.layers.{i}.kernel"] + tensors[f"policy.layers.{i}.bias"]
            if i + 1 < layers:
                x = np.maximum(x, 0.0)
        ours = 2.0 * np.tanh(x[:, :1])
        theirs = offline_peers.policy_fn(peer, data, dt)
        want = np.stack([theirs(o) for o in obs])
        np.testing.assert_allclose(ours, want, rtol=1e-5, atol=1e-6)


@pytest.mark.skipif(stride_binary() is None, reason="no target/*/stride binary (built by cargo)")
def test_a_rust_env_evaluation_plays_the_episodes_a_running_evaluator_would(tmp_path: Path) -> None:
    """Each peer evaluation of a Rust env is a fresh `stride actor`; with
    `first_episode` it plays the next episodes of the evaluator's sequence, so two
    evaluations of 2 episodes play what one evaluator of 4 plays (stride's
    evaluators keep one counter across versions)."""
    exe = stride_binary()
    assert exe is not None
    settings = offline_peers.Settings(
        [8, 8], 16, 1, 3e-4, 3e-4, None, 0, 0.0, 5.0, 0.99, 3, 1.0, 0.0, 2.0, "per_dt", False, 1, 1, 1, 1000
    )
    data = offline_peers.TrainData([], [1.0], None, 2.0)
    blob = offline_peers.stride_policy(offline_peers.make_algo("bc", settings, 3, 1), "bc", data, 3, 1, 0)
    # Gym's dense reward: every episode's return tells its start state apart.
    env = {"name": "pendulum", "episode_seconds": 0.5, "reward": {"kind": "dense"}}
    spec = offline_peers.EvalSpec(0.02, "pendulum", 1, 11, 25, {}, None, {}, env)

    def evaluator(name: str) -> offline_peers.StrideEvaluator:
        (tmp_path / name).mkdir()
        return offline_peers.StrideEvaluator(spec, exe, tmp_path / name, 0)

    split = evaluator("split")
    first, second = split.play_weights(blob, 2), split.play_weights(blob, 2)
    whole = evaluator("whole").play_weights(blob, 4)
    assert [e["episode"] for e in first + second] == [e["episode"] for e in whole] == [0, 1, 2, 3]
    assert [e["return"] for e in first + second] == [e["return"] for e in whole]
    assert len({e["return"] for e in whole}) == 4, "four different start states"
