"""FetchPush-v4 of gymnasium-robotics 1.4.2 on mujoco 3.17.0, timed like `strata bench env`:
the raw rate is mj_step calls per second of time inside mj_step during the one-environment
run (the env's own substep loop, timed), then 1, 8 and 32 environments with a batched
numpy (256, 256) policy.

gymnasium-robotics 1.4.2 compares numpy joint types with mujoco 3.17's enum objects, which no
longer compare equal (an AssertionError at reset); its mujoco_utils gets the enum values as
plain ints here, nothing else is changed.
"""
import json
import sys
import time
import types

import gymnasium as gym
import mujoco
import numpy as np
import gymnasium_robotics
from gymnasium_robotics.utils import mujoco_utils

joint_types = types.SimpleNamespace(**{k: int(getattr(mujoco.mjtJoint, k)) for k in dir(mujoco.mjtJoint) if k.startswith("mjJNT_")})
mujoco_utils.mujoco = types.SimpleNamespace(**{**{k: getattr(mujoco, k) for k in dir(mujoco) if not k.startswith("__")}, "mjtJoint": joint_types})
gym.register_envs(gymnasium_robotics)

SECONDS = float(sys.argv[1]) if len(sys.argv) > 1 else 3.0
SKILL_DIM, SKILL_LENGTH = 2, 50


def make():
    return gym.make("FetchPush-v4").unwrapped


class TimedMujoco(types.SimpleNamespace):
    """The mujoco module with mj_step timed: the raw physics rate on the states the run visits."""

    def __init__(self):
        super().__init__(**{k: getattr(mujoco, k) for k in dir(mujoco) if not k.startswith("__") and k != "mj_step"})
        self.steps, self.seconds = 0, 0.0

    def mj_step(self, model, data, nstep=1):
        start = time.perf_counter()
        mujoco.mj_step(model, data, nstep=nstep)
        self.seconds += time.perf_counter() - start
        self.steps += nstep


def policy(rng, n_in, n_out):
    sizes = [n_in, 256, 256, 2 * n_out]
    layers = [(rng.standard_normal((a, b)).astype(np.float32) / np.sqrt(a), np.zeros(b, np.float32)) for a, b in zip(sizes, sizes[1:])]

    def act(x):
        for i, (w, b) in enumerate(layers):
            x = x @ w + b
            if i < len(layers) - 1:
                x = np.maximum(x, 0)
        mean, log_std = np.split(x, 2, axis=1)
        u = mean + np.exp(np.clip(log_std, -5, 2)) * rng.standard_normal(mean.shape).astype(np.float32)
        return np.tanh(u)

    return act


def env_rate(n, timed=None):
    rng = np.random.default_rng(7)
    envs = [make() for _ in range(n)]
    for e in envs:
        if timed is not None:
            e._mujoco = timed
    obs = np.stack([e.reset(seed=i)[0]["observation"] for i, e in enumerate(envs)]).astype(np.float32)
    s0 = obs.copy()
    z = rng.uniform(-1, 1, (n, SKILL_DIM)).astype(np.float32)
    act = policy(rng, obs.shape[1] + SKILL_DIM, 4)
    t, steps, start = 0, 0, time.perf_counter()
    while time.perf_counter() - start < SECONDS:
        actions = act(np.concatenate([obs - s0, z], axis=1))
        for i, e in enumerate(envs):
            obs[i] = e.step(actions[i])[0]["observation"]
        t += 1
        steps += n
        if t % SKILL_LENGTH == 0:
            obs = np.stack([e.reset()[0]["observation"] for e in envs]).astype(np.float32)
            s0 = obs.copy()
            z = rng.uniform(-1, 1, (n, SKILL_DIM)).astype(np.float32)
    return steps / (time.perf_counter() - start)


timed = TimedMujoco()
rates = {1: env_rate(1, timed)}
raw = timed.steps / timed.seconds
sizes = {}
for n in (1, 8, 32):
    rate = rates.get(n) or env_rate(n)
    sizes[str(n)] = {"env_steps_per_s": rate, "physics_fraction": rate * 20 / raw}
print(json.dumps({"benchmark": "env", "implementation": "gymnasium-robotics 1.4.2 FetchPush-v4, mujoco 3.17.0 python, numpy policy",
                  "results": [{"env": "fetch_push", "substeps": 20, "raw_physics_steps_per_s": raw, "num_envs": sizes}]}, indent=2))
