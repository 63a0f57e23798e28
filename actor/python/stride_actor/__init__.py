"""stride's Python actors: any Gymnasium environment, at any frame skip, publishing
δt-tagged trajectory chunks to a stride replay over iceoryx2 (same host) or gRPC
``Insert`` (another host), and following the learner's policy.

Run one with ``python -m stride_actor --help``.

Layout
------
- :mod:`stride_actor._native` — the Rust actor client (``actor/python-ext``, a PyO3
  extension): the channel to the replay over iceoryx2 or ``Insert``, the sender core
  of ``docs/PROTOCOL.md``. Built by ``setup_venv.sh`` (or ``pip install``, via maturin).
- :mod:`stride_actor.channel` — gRPC channels to the learner: ``http://`` plain, ``https://`` TLS.
- :mod:`stride_actor.envs` — env adapters, frame skip, δt from the simulator.
- :mod:`stride_actor.behaviour` — scripted, random, learned behaviour.
- :mod:`stride_actor.kitchen_script` — the scripted FrankaKitchen sub-tasks.
- :mod:`stride_actor.kitchen_tasks` — which kitchen sub-tasks a recording completed.
- :mod:`stride_actor.policy` — the policy format in numpy, ``WatchPolicy``.
- :mod:`stride_actor.onnx_export` — the policy as an ONNX model.
- :mod:`stride_actor.actor` — the episode loop, its chunks and episode lines.
- :mod:`stride_actor.bench` — the cost of publishing per step (``stride bench python-actor``).
- :mod:`stride_actor.pb` — generated gRPC stubs (``generate_stubs.py``).
"""
