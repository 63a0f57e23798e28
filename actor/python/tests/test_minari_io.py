"""``stride_actor.minari_io``: what a Minari dataset must hold to be served by stride,
refused naming the dataset, episode and field before any chunk is written. The round
trip (recording → Minari → recording, equal transitions) is tested from Rust with
real recordings (``tests/tests/minari.rs``)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from stride_actor.minari_io import DatasetError, dataset_id, import_chunks
from stride_actor.pb.stride.v1 import chunk_pb2

T = 70  # more than one chunk of 64 steps


def make(name: str, obs=None, act=None, reward=None, term=None, trunc=None, act_space=None) -> str:
    import minari
    from minari.data_collector import EpisodeBuffer

    buffer = EpisodeBuffer(
        observations=np.arange((T + 1) * 3, dtype=np.float32).reshape(T + 1, 3) if obs is None else obs,
        actions=np.full((T, 1), 0.5, np.float32) if act is None else act,
        rewards=np.ones(T, np.float32) if reward is None else reward,
        terminations=np.zeros(T, bool) if term is None else term,
        truncations=np.r_[np.zeros(T - 1, bool), True] if trunc is None else trunc,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            name,
            [buffer],
            observation_space=gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
            action_space=act_space or gym.spaces.Box(-1.0, 1.0, (1,), np.float32),
        )
    return name


@pytest.fixture(autouse=True)
def minari_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))


def test_a_foreign_dataset_becomes_chunks_of_one_actor_with_records() -> None:
    name = make("ok/plain-v0")
    chunks = [chunk_pb2.Chunk.FromString(c) for c in import_chunks(name, 0.05, "toy", 9)]
    assert [c.step_count for c in chunks] == [64, 6]
    first, last = chunks
    assert first.episode_start and first.episode_record and not last.episode_record
    assert last.truncated and not last.terminal and list(last.final_obs) == [210.0, 211.0, 212.0]
    assert {c.actor_id for c in chunks} == {9} and [c.sequence for c in chunks] == [0, 1]
    assert first.env_id == "toy" and first.dt == 0.05 and first.schema_version == 3


@pytest.mark.parametrize(
    ("name", "change", "field"),
    [
        ("bad/nan-v0", {"reward": np.r_[np.zeros(T - 1, np.float32), np.nan].astype(np.float32)}, "rewards"),
        ("bad/inf-obs-v0", {"obs": np.full((T + 1, 3), np.inf, np.float32)}, "observations"),
        ("bad/short-obs-v0", {"obs": np.zeros((T, 3), np.float32)}, "observations"),
        ("bad/rewards-v0", {"reward": np.ones(T - 1, np.float32)}, "rewards"),
        ("bad/early-end-v0", {"term": np.r_[True, np.zeros(T - 1, bool)]}, "terminations"),
        ("bad/unbounded-v0", {"act_space": gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)}, "action_space"),
    ],
)
def test_a_dataset_stride_cannot_serve_is_refused_naming_the_field(name, change, field) -> None:
    make(name, **change)
    with pytest.raises(DatasetError, match=f"minari dataset {name}: .*{field}"):
        list(import_chunks(name, 0.05, "toy", 0))


def test_an_unknown_period_or_env_or_dataset_is_refused() -> None:
    name = make("bad/nodt-v0")
    with pytest.raises(DatasetError, match="dt: no stride metadata and no env spec"):
        list(import_chunks(name, None, "toy", 0))
    with pytest.raises(DatasetError, match="env_spec: the dataset names no env"):
        list(import_chunks(name, 0.05, None, 0))
    with pytest.raises(DatasetError, match="dt: -1"):
        list(import_chunks(name, -1.0, "toy", 0))
    with pytest.raises(DatasetError, match=r"env_id: .* longer than 32 bytes"):
        list(import_chunks(name, 0.05, "x" * 33, 0))
    with pytest.raises(DatasetError, match="cannot be loaded"):
        list(import_chunks("nowhere/none-v0", 0.05, "toy", 0))


def test_a_dataset_served_as_a_known_env_must_have_its_observation_layout() -> None:
    name = make("bad/not-kitchen-v0")
    with pytest.raises(DatasetError, match=r"observations: 3 floats, but `kitchen` observations have 59"):
        list(import_chunks(name, 0.08, "kitchen", 0))
    assert list(import_chunks(name, 0.02, "pendulum", 0)), "3 floats is the pendulum's layout"


def test_dataset_ids_carry_the_period_in_microseconds() -> None:
    assert dataset_id("shared", "door-open", 0.0125) == "shared/door-open-dt12500us-v0"
    assert dataset_id("shared", "pendulum", 0.005) == "shared/pendulum-dt5000us-v0"
