"""pytest tests of the ``stride_actor`` package itself: env wrappers and δt, episode
length, behaviour noise, chunking, and the extension module's error messages.

The multi-process guarantees (kill -9 of the replay, TLS, tokens) are tested from
Rust with real replays (``tests/tests/python_actor.rs``); these run in-process.
"""

from __future__ import annotations

import os
import uuid

import numpy as np
import pytest

from stride_actor import _native
from stride_actor.actor import ActorSettings, Chunk, episode_record, episode_seed, episode_steps, run_actor
from stride_actor.behaviour import make_behaviour
from stride_actor.envs import EnvError, make_env


class Collector:
    """A publisher that keeps the steps (the loop's sink in these tests)."""

    def __init__(self) -> None:
        self.spec: tuple | None = None
        self.steps: list[tuple[np.ndarray, np.ndarray, float, str | None, np.ndarray | None]] = []
        self.flushes = 0

    def begin(self, env_id: str, dt: float, obs_dim: int, act_dim: int, chunk_steps: int = 64) -> None:
        self.spec = (env_id, dt, obs_dim, act_dim, chunk_steps)

    def step(self, obs, act, reward, end=None, final_obs=None) -> None:
        self.steps.append((obs, act, reward, end, final_obs))

    def flush(self) -> None:
        self.flushes += 1


def test_episode_steps_follow_the_rust_rule() -> None:
    assert episode_steps(5.0, 0.0125) == 400
    assert episode_steps(5.0, 0.005) == 1000
    # 0.3 / 0.1 is 2.9999999999999996 in floating point: the nearest whole number.
    assert episode_steps(0.3, 0.1) == 3
    # Not a whole number of steps: rounded up, so an episode lasts at least its length.
    assert episode_steps(1.0, 0.3) == 4
    with pytest.raises(ValueError, match="episode_seconds"):
        episode_steps(0.0, 0.01)
    with pytest.raises(ValueError, match="episode_seconds"):
        episode_steps(1.0, float("nan"))


def test_episode_seeds_are_fixed_per_episode_and_differ_between_episodes() -> None:
    assert episode_seed(7, 3) == episode_seed(7, 3)
    assert len({episode_seed(7, e) for e in range(100)}) == 100
    assert episode_seed(7, 0) != episode_seed(8, 0)


def test_first_episode_plays_a_long_runs_later_episodes() -> None:
    def run(first: int, episodes: int) -> list[tuple[int, float]]:
        env = make_env("Pendulum-v1", 1, 0, 20)
        behaviour = make_behaviour("random", env, np.random.default_rng(0))
        settings = ActorSettings(
            actor_id=1,
            env="Pendulum-v1",
            frame_skip=1,
            seed=3,
            episodes=episodes,
            episode_seconds=0.0,
            episode_steps=20,
            first_episode=first,
        )
        sink = Collector()
        results = run_actor(settings, env, behaviour, sink)
        # The start state (first observation) of each episode, by its index.
        starts = [sink.steps[i * 20][0] for i in range(len(results))]
        return [(r.episode, float(s[0])) for r, s in zip(results, starts, strict=True)]

    long, later = run(0, 5), run(3, 2)
    assert [e for e, _ in later] == [3, 4], "numbered from first_episode; `episodes` counts from it"
    assert later == long[3:], "the same start states as the long run's episodes 3 and 4"
    assert run(0, 2) != later


def test_dt_is_read_from_the_simulator_times_the_frame_skip() -> None:
    # A MuJoCo env: the model's timestep times the frame skip (Hopper: 0.002 s).
    for frame_skip in (1, 4, 8):
        env = make_env("Hopper-v5", frame_skip, 0, 10)
        assert env.dt == pytest.approx(0.002 * frame_skip, rel=1e-12)
    # Without a MuJoCo model: the env's own `dt` (Pendulum: 0.05 s), actions repeated.
    pendulum = make_env("Pendulum-v1", 2, 0, 10)
    assert pendulum.dt == pytest.approx(0.1) and pendulum.repeat == 2
    with pytest.raises(EnvError, match="frame_skip"):
        make_env("Pendulum-v1", 0, 0, 10)
    with pytest.raises(EnvError, match="fixed_task"):
        make_env("Pendulum-v1", 1, 0, 10, fixed_task=3)


def test_episodes_end_truncated_at_their_length_and_every_step_is_published() -> None:
    env = make_env("Pendulum-v1", 1, 0, 150)
    behaviour = make_behaviour("random", env, np.random.default_rng(0))
    settings = ActorSettings(
        actor_id=1, env="Pendulum-v1", frame_skip=1, seed=3, episodes=2, episode_seconds=0.0, episode_steps=150
    )
    sink = Collector()
    results = run_actor(settings, env, behaviour, sink)
    assert [r.steps for r in results] == [150, 150] and all(r.complete for r in results)
    # The publisher learns the env's shape and δt (it cuts the chunks).
    assert sink.spec is not None and sink.spec[0] == "Pendulum-v1" and sink.spec[2:] == (3, 1, 64)
    assert sink.spec[1] == pytest.approx(0.05)
    assert len(sink.steps) == 300
    ends = [i for i, step in enumerate(sink.steps) if step[3] is not None]
    assert ends == [149, 299] and all(sink.steps[i][3] == "truncated" for i in ends)
    for i in ends:
        final_obs = sink.steps[i][4]
        assert final_obs is not None and final_obs.shape == (3,)
    assert all(s[4] is None for i, s in enumerate(sink.steps) if i not in ends)
    assert all(s[0].dtype == np.float32 and s[1].dtype == np.float32 for s in sink.steps)
    assert abs(sum(s[2] for s in sink.steps[:150]) - results[0].episode_return) < 1e-6
    assert sink.flushes == 0, "no stop, so no unfinished episode"


def test_the_extension_cuts_steps_into_chunks_and_names_bad_steps() -> None:
    prefix = f"stride-pytest/{os.getpid()}-{uuid.uuid4().hex[:8]}"
    publisher = _native.Publisher.shm(6, prefix, 1024, confirm_timeout=0.2)
    try:
        with pytest.raises(_native.ActorError, match="step before begin"):
            publisher.step(np.zeros(3, np.float32), np.zeros(1, np.float32), 0.0)
        publisher.begin("pytest", 0.05, 3, 1, 4)
        with pytest.raises(_native.ActorError, match="obs"):
            publisher.step(np.zeros(2, np.float32), np.zeros(1, np.float32), 0.0)
        with pytest.raises(ValueError, match="end"):
            publisher.step(np.zeros(3, np.float32), np.zeros(1, np.float32), 0.0, "done", np.zeros(3, np.float32))
        with pytest.raises(ValueError, match="final_obs"):
            publisher.step(np.zeros(3, np.float32), np.zeros(1, np.float32), 0.0, "terminal")
    finally:
        publisher.close()


def test_random_and_noisy_scripted_actions_stay_in_bounds_and_the_noise_is_there() -> None:
    env = make_env("door-open", 5, 0, 50, fixed_task=0)
    rng = np.random.default_rng(1)
    random = make_behaviour("random", env, rng)
    obs = env.reset(seed=0)
    actions = np.stack([random.act(obs) for _ in range(500)])
    assert (actions >= env.act_low).all() and (actions <= env.act_high).all()
    assert actions.std(axis=0).min() > 0.4, "uniform on [-1, 1] has std 0.58"
    clean = make_behaviour("scripted", env, np.random.default_rng(2), 0.0)
    noisy = make_behaviour("scripted", env, np.random.default_rng(2), 0.3)
    clean.begin_episode()
    noisy.begin_episode()
    difference = np.stack([noisy.act(obs) - clean.act(obs) for _ in range(300)])
    # Clipping to [-1, 1] only shrinks the noise.
    assert 0.1 < difference.std() <= 0.3 + 0.02
    assert (np.abs(difference) <= 2.0).all()
    with pytest.raises(ValueError, match="policy"):
        make_behaviour("scripted", make_env("Pendulum-v1", 1, 0, 10), rng)


def test_the_extension_names_the_setting_it_refuses(tmp_path) -> None:
    with pytest.raises(_native.InvalidConfig, match="tls_ca"):
        _native.Publisher.insert(1, "https://127.0.0.1:9")
    with pytest.raises(_native.InvalidConfig, match="token_file"):
        _native.Publisher.insert(1, "http://127.0.0.1:9", token_file=str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="confirm_timeout"):
        _native.Publisher.insert(1, "http://127.0.0.1:9", confirm_timeout=-1.0)
    # Addresses by the Rust clients' rule: https needs its CA, other schemes are refused.
    _native.check_endpoint("http://127.0.0.1:9")
    with pytest.raises(_native.InvalidConfig, match="tls_ca"):
        _native.check_endpoint("https://127.0.0.1:9")
    with pytest.raises(_native.InvalidConfig, match="CA certificate"):
        _native.check_endpoint("https://127.0.0.1:9", str(tmp_path / "missing.pem"))
    assert isinstance(_native.PROCESS_INCARNATION, int) and _native.PROCESS_INCARNATION != 0
    assert _native.CHUNK_SCHEMA_VERSION == 3


def test_a_chunk_of_the_wrong_type_is_refused_naming_the_field_and_no_replay_is_named() -> None:
    # A unique iceoryx2 prefix: nothing else uses these services, and closing
    # the publisher removes them from /dev/shm.
    prefix = f"stride-pytest/{os.getpid()}-{uuid.uuid4().hex[:8]}"
    publisher = _native.Publisher.shm(5, prefix, 1024, confirm_timeout=0.2)
    try:
        with pytest.raises(_native.NoReplay, match="no replay subscribed"):
            publisher.wait_for_replay(0.2)
        chunk = Chunk(
            sequence=0,
            episode_id=0,
            first_step=0,
            env_id="pytest",
            dt=0.05,
            obs=np.zeros((2, 3), dtype=np.float64),  # float64: not what the layout holds
            act=np.zeros((2, 1), dtype=np.float32),
            reward=np.zeros(2, dtype=np.float32),
            episode_start=True,
        )
        with pytest.raises(ValueError, match="obs: expected a float32 array"):
            publisher.publish(chunk)
        assert publisher.chunks == 0
        # Nothing was published, so nothing waits for a confirmation.
        assert publisher.confirm(0.1)
    finally:
        publisher.close()


def test_the_config_is_parsed_defaulted_and_checked_by_rust(tmp_path) -> None:
    import json

    good = tmp_path / "actor.toml"
    good.write_text('actor_id = 4\nseed = 9\n[python]\ngym_id = "Pendulum-v1"\n')
    config = json.loads(_native.load_config(str(good)))
    defaults = json.loads(_native.default_config())
    # Every default filled in, the same as the Rust actor's.
    assert config["chunk_steps"] == defaults["chunk_steps"] == 64
    assert config["wait_for_replay_seconds"] == defaults["wait_for_replay_seconds"]
    assert config["python"]["frame_skip"] == 1 and config["python"]["fixed_task"] is None
    assert config["policy"]["kind"] == "scripted" and config["publish"] is True
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("actor_id = 4\nseed = 9\nchunk_step = 8\n")
    with pytest.raises(_native.InvalidConfig, match="unknown field `chunk_step`"):
        _native.load_config(str(unknown))
    bad = tmp_path / "bad.toml"
    bad.write_text('actor_id = 4\nseed = 9\nchunk_steps = 0\n[python]\ngym_id = "x"\nframe_skip = 0\n')
    # Every problem, each naming its field.
    with pytest.raises(_native.InvalidConfig, match=r"python\.frame_skip.*chunk_steps"):
        _native.load_config(str(bad))
    # A command line's values (`config_of_args`) are checked by the same rules, naming the field.
    with pytest.raises(_native.InvalidConfig, match=r"first_episode: invalid value: integer `-1`"):
        _native.config_toml('{"actor_id": 4, "seed": 9, "first_episode": -1, "python": {"gym_id": "Pendulum-v1"}}')


def test_a_policy_file_that_is_missing_or_not_a_policy_is_refused_naming_the_setting(tmp_path) -> None:
    with pytest.raises(_native.InvalidConfig, match=r"policy\.weights"):
        _native.LearnedPolicy.file(str(tmp_path / "missing.safetensors"))
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file")
    with pytest.raises(_native.InvalidConfig, match=r"policy\.weights"):
        _native.LearnedPolicy.file(str(junk))


def test_episode_records_are_checked_by_rust_naming_the_field() -> None:
    prefix = f"stride-pytest/{os.getpid()}-{uuid.uuid4().hex[:8]}"
    publisher = _native.Publisher.shm(7, prefix, 1024, confirm_timeout=0.2)
    env = make_env("Pendulum-v1", 1, 0, 10)
    source = {
        "stride_version": _native.STRIDE_VERSION,
        "stride_commit": _native.STRIDE_COMMIT,
        "actor_id": 7,
        "env": env.provenance(10),
        "behaviour": {"kind": "random", "settings": {}},
        "actor_config": _native.config_toml('{"actor_id": 7, "seed": 1, "python": {"gym_id": "Pendulum-v1"}}'),
    }
    record = episode_record(_native.EPISODE_RECORD_SCHEMA, source, 0, 5, None, None)
    try:
        with pytest.raises(_native.ActorError, match="set_episode_record before begin"):
            publisher.set_episode_record(record)
        publisher.begin("pytest", env.dt, 3, 1, 4)
        publisher.set_episode_record(record)
        with pytest.raises(ValueError, match=r"episode_record\.schema"):
            publisher.set_episode_record(record.replace("stride.episode/1", "stride.episode/9"))
        with pytest.raises(ValueError, match="sede"):
            publisher.set_episode_record(record.replace('"seed"', '"sede"'))
        with pytest.raises(ValueError, match=r"episode\.task"):
            bad_task = episode_record(_native.EPISODE_RECORD_SCHEMA, source, 0, 5, [1], None)  # type: ignore[arg-type]
            publisher.set_episode_record(bad_task)
        publisher.step(np.zeros(3, np.float32), np.zeros(1, np.float32), 0.0)
        with pytest.raises(_native.ActorError, match="is open"):
            publisher.set_episode_record(record)
    finally:
        publisher.close()
    # The config a record keeps: the Python actor's settings, without the Rust env's.
    toml = str(source["actor_config"])
    assert 'gym_id = "Pendulum-v1"' in toml and "pendulum" not in toml.replace("Pendulum-v1", "")


def test_a_door_open_episode_replays_from_its_seed_and_task_in_a_fresh_env() -> None:
    first = make_env("door-open", 5, 11, 30)
    obs = first.reset(seed=123)
    task = first.task()
    assert task is not None and task["mt1_seed"] == 11 and not task["fixed_task"]
    actions = np.random.default_rng(0).uniform(-1, 1, (30, first.act_dim)).astype(np.float32)
    recorded = [obs] + [first.step(a)[0] for a in actions]
    # A second episode of the first env moves its task on; a fresh env given the
    # record's seed and task plays the first one again, bit for bit.
    first.reset(seed=124)
    again = make_env("door-open", 5, 11, 30)
    replayed = [again.reset(seed=123, task=task)] + [again.step(a)[0] for a in actions]
    assert all(np.array_equal(a, b) for a, b in zip(recorded, replayed, strict=True))
    with pytest.raises(EnvError, match=r"episode\.task\.mt1_seed"):
        make_env("door-open", 5, 12, 30).reset(seed=1, task=task)
    with pytest.raises(EnvError, match=r"episode\.task\.task_index"):
        again.reset(seed=1, task={**task, "task_index": 50})
    with pytest.raises(EnvError, match=r"episode\.task"):
        make_env("Pendulum-v1", 1, 0, 10).reset(seed=1, task=task)


def test_an_unknown_kitchen_sub_task_is_refused_naming_the_setting() -> None:
    with pytest.raises(EnvError, match=r"tasks_to_complete: 'toaster' is not a FrankaKitchen sub-task"):
        make_env("kitchen", 40, 0, 10, {"tasks_to_complete": ["microwave", "toaster"]})
    with pytest.raises(EnvError, match=r"tasks_to_complete: a non-empty list"):
        make_env("kitchen", 40, 0, 10, {"tasks_to_complete": []})


class HoldingLearner:
    """A learner's versions as `LearnedPolicy` shows them, published the way a
    learner with `hold_for_evaluators = 1` does: version v + 1 only once v was
    reported played."""

    def __init__(self, last: int) -> None:
        self.latest_version: int | None = 0
        self.last = last
        self.reports: list[tuple[int, int]] = []
        self.version: int | None = None
        self.step: int | None = None

    def report_played(self, actor_id: int, version: int) -> None:
        self.reports.append((actor_id, version))
        if self.latest_version is not None and version == self.latest_version < self.last:
            self.latest_version += 1

    def wait_first(self, give_up_after: float) -> bool:
        return True

    def begin_episode(self) -> bool:
        self.version = self.latest_version
        self.step = None if self.version is None else 100 * self.version
        return True

    def act(self, obs, dt, deterministic, eps):
        return np.zeros(1, dtype=np.float32)


def test_an_evaluator_reports_each_version_played_so_a_holding_learner_can_go_on() -> None:
    import threading

    from stride_actor.behaviour import LearnedBehaviour

    env = make_env("Pendulum-v1", 1, 0, 5)
    learner = HoldingLearner(last=2)
    behaviour = LearnedBehaviour(env, learner, np.random.default_rng(0), deterministic=True)  # type: ignore[arg-type]
    settings = ActorSettings(
        actor_id=7,
        env="Pendulum-v1",
        frame_skip=1,
        seed=3,
        episodes=6,
        episode_seconds=0.0,
        episode_steps=5,
        policy="learned",
        episodes_per_version=2,
    )
    # Without the reports the evaluator would wait for version 1 forever.
    stop = threading.Event()
    timer = threading.Timer(20.0, stop.set)
    timer.start()
    try:
        results = run_actor(settings, env, behaviour, Collector(), stop=stop)
    finally:
        timer.cancel()
    assert [r.policy_version for r in results] == [0, 0, 1, 1, 2, 2]
    assert learner.reports == [(7, 0), (7, 1)], "each version once, after its episodes"
