#!/usr/bin/env python3
"""Record gymnasium's own Pendulum-v1 for strata's test of its `pendulum` environment
(actor/src/env/pendulum.rs): from given states, a fixed torque sequence, every state (f64)
and observation (f32). Writes actor/tests/data/pendulum-v1.json.

usage: python3 -m pip install gymnasium==1.4.0 && python3 scripts/record_pendulum.py

Torques are multiples of 1/8 N m, exact as strata's normalised f32 actions (u = 2 a).
"""

import json
import math
import pathlib

import gymnasium as gym
import numpy as np

OUT = pathlib.Path(__file__).resolve().parents[1] / "actor/tests/data/pendulum-v1.json"


def episode(env, start, torques):
    env.reset(seed=0)
    env.unwrapped.state = np.array(start, dtype=np.float64)
    states, observations = [], []
    for u in torques:
        obs, _reward, _terminated, _truncated, _info = env.step(np.array([u], dtype=np.float64))
        states.append([float(x) for x in env.unwrapped.state])
        observations.append([float(x) for x in obs])
    return {"start": start, "torques": torques, "states": states, "observations": observations}


def main():
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(7)
    episodes = [
        # Hanging down, pushed one way then the other: swings through the speed clip.
        episode(env, [math.pi, 0.0], [2.0] * 40 + [-2.0] * 40 + [0.0] * 20),
        # Near upright, falling; random torques.
        episode(env, [0.1, -0.5], [float(x) / 8 for x in rng.integers(-16, 17, size=100)]),
        # Out of range torques are clipped to [-2, 2].
        episode(env, [-2.0, 3.0], [3.0, -5.0, 1.125, -0.875] * 10),
    ]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("[\n" + ",\n".join(json.dumps(e) for e in episodes) + "\n]\n")
    print(f"wrote {OUT} ({sum(len(e['torques']) for e in episodes)} steps, gymnasium {gym.__version__})")


if __name__ == "__main__":
    main()
