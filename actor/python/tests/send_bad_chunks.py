"""Sends deliberately broken chunks from Python, then one good chunk, over iceoryx2
(--service-prefix) or Insert (--replay): a NaN observation and an action of the
wrong width for the table. Exit 0 when the good chunk is confirmed."""

import argparse
import sys

import numpy as np

from stride_actor._native import Publisher
from stride_actor.actor import Chunk


def chunk(seq, obs_dim, act_dim, nan=False):
    obs = np.zeros((4, obs_dim), dtype=np.float32)
    if nan:
        obs[2, 1] = np.nan
    return Chunk(
        sequence=seq,
        episode_id=0,
        first_step=0,
        env_id="bad-input",
        dt=0.05,
        obs=obs,
        act=np.zeros((4, act_dim), dtype=np.float32),
        reward=np.zeros(4, dtype=np.float32),
        episode_start=True,
        truncated=True,
        final_obs=np.zeros(obs_dim, dtype=np.float32),
    )


p = argparse.ArgumentParser()
p.add_argument("--service-prefix")
p.add_argument("--replay")
args = p.parse_args()
good = chunk(0, 3, 1)
if args.service_prefix:
    pub = Publisher.shm(91, args.service_prefix, 1024)
    assert pub.wait_for_replay(30.0)
else:
    pub = Publisher.insert(91, args.replay)
for c in (good, chunk(1, 3, 1, nan=True), chunk(2, 3, 2), chunk(3, 3, 1)):
    pub.publish(c)
ok = pub.confirm(30.0)
pub.close()
sys.exit(0 if ok else 1)
