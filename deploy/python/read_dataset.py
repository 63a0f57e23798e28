"""Read a stride MCAP dataset with the standard Python tools, no stride code.

    pip install mcap mcap-protobuf-support numpy
    python deploy/python/read_dataset.py 'runs/default/data/*.mcap'

Each message on a `/stride/<env>/dt_<δt>` topic is one `stride.v1.Chunk`
(decoded from the schema embedded in the file). Prints per-topic episode
counts, transitions and mean undiscounted episode return.
"""

import glob
import sys
from collections import defaultdict

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(pattern: str) -> None:
    steps = defaultdict(int)
    returns = defaultdict(lambda: defaultdict(float))
    ended = defaultdict(set)
    for path in sorted(glob.glob(pattern)):
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, channel, message, chunk in reader.iter_decoded_messages():
                assert schema.name == "stride.v1.Chunk"
                obs = np.asarray(chunk.obs, dtype=np.float32).reshape(chunk.step_count, chunk.obs_dim)
                assert obs.shape[0] == len(chunk.reward)
                key = (chunk.actor_id, chunk.episode_id)
                steps[channel.topic] += chunk.step_count
                returns[channel.topic][key] += float(np.sum(chunk.reward))
                if chunk.terminal or chunk.truncated:
                    ended[channel.topic].add(key)
    for topic in sorted(steps):
        done = [returns[topic][k] for k in ended[topic]]
        mean = np.mean(done) if done else float("nan")
        print(f"{topic:28s} episodes {len(ended[topic]):4d}  steps {steps[topic]:8d}  mean return {mean:9.3f}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "runs/default/data/*.mcap")
