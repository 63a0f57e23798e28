"""Prints the control period of an env at a frame skip, read straight from the
simulator without stride_actor: MuJoCo's model.opt.timestep × frame_skip, or the
env's dt × frame_skip for non-MuJoCo envs. Usage: sim_dt.py ENV FRAME_SKIP."""

import sys

name, fs = sys.argv[1], int(sys.argv[2])
if name == "door-open":
    import metaworld

    mt1 = metaworld.MT1("door-open-v3", seed=0)
    env = mt1.train_classes["door-open-v3"]()
    print(repr(float(env.model.opt.timestep) * fs))
elif name == "kitchen":
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    robot = gym.make("FrankaKitchen-v1").unwrapped.robot_env
    print(repr(float(robot.model.opt.timestep) * fs))
else:
    import gymnasium as gym

    env = gym.make(name).unwrapped
    model = getattr(env, "model", None)
    print(repr(float(model.opt.timestep) * fs if model is not None else float(env.dt) * fs))
