"""Records episodes of the Python originals for strata's replay example (scripts/parity.sh).

Per environment: reset(seed=0), the MuJoCo state (mjSTATE_INTEGRATION) after the reset, 40
fixed pseudo-random actions, every observation, every step's reward and termination, and the
goal of a goal environment (its `desired_goal`). gymnasium-robotics 1.4.2 gets mujoco
3.17's joint-type enums as plain ints (its comparison with numpy ints fails otherwise).
"""
import json
import sys
import types

import gymnasium as gym
import mujoco
import numpy as np
import gymnasium_robotics
from gymnasium_robotics.utils import mujoco_utils

joint_types = types.SimpleNamespace(**{k: int(getattr(mujoco.mjtJoint, k)) for k in dir(mujoco.mjtJoint) if k.startswith("mjJNT_")})
mujoco_utils.mujoco = types.SimpleNamespace(**{**{k: getattr(mujoco, k) for k in dir(mujoco) if not k.startswith("__")}, "mjtJoint": joint_types})
gym.register_envs(gymnasium_robotics)

ENVS = [
    ("fetch_reach", "FetchReach-v4", {}, ""),
    ("fetch_push", "FetchPush-v4", {}, ""),
    ("fetch_slide", "FetchSlide-v4", {}, ""),
    ("fetch_pick_and_place", "FetchPickAndPlace-v4", {}, ""),
    ("hand_reach", "HandReach-v3", {}, ""),
    ("ant", "Ant-v5", {}, ""),
    ("ant", "Ant-v5", {"include_cfrc_ext_in_observation": False}, "contact_forces = false"),
    ("half_cheetah", "HalfCheetah-v5", {}, ""),
]

episodes = []
for kind, name, kwargs, config in ENVS:
    env = gym.make(name, **kwargs).unwrapped
    obs, _ = env.reset(seed=0)
    model, data = env.model, env.data
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state, spec)
    rng = np.random.default_rng(1)
    # float32 values, as strata's actions are: chaotic bodies amplify any rounding difference.
    actions = rng.uniform(-1, 1, (40, env.action_space.shape[0])).astype(np.float32).astype(np.float64)
    flat = lambda o: (o["observation"] if isinstance(o, dict) else o).tolist()
    observations, rewards, terminated = [flat(obs)], [], []
    goal = obs["desired_goal"].tolist() if isinstance(obs, dict) else None
    for a in actions:
        o, r, done, _, _ = env.step(a)
        observations.append(flat(o))
        rewards.append(float(r))
        terminated.append(bool(done))
    episodes.append({"env": kind, "python": name, "config": config, "state": state.tolist(), "actions": actions.tolist(), "obs": observations, "rewards": rewards, "terminated": terminated, "goal": goal})

with open(sys.argv[1], "w") as f:
    json.dump(episodes, f)
