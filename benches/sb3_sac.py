"""Stable-Baselines3's SAC on a gymnasium environment: train for --steps, evaluating the
deterministic policy on --eval-episodes episodes every --eval-every steps; print JSON
{"env", "seed", "evaluations": [[steps, mean return], ...], "seconds"}.

Run by benches/sac-vs-sb3 from its own virtual environment (stable-baselines3, gymnasium
and PyTorch from PyPI); never a dependency of strata.
"""

import argparse
import json
import time

import gymnasium as gym
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.evaluation import evaluate_policy


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--env", required=True)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--steps", type=int, required=True)
    p.add_argument("--eval-every", type=int, default=5000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--learning-rate", type=float, default=3e-4)
    p.add_argument("--learning-starts", type=int, default=100)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    env = gym.make(a.env)
    eval_env = gym.make(a.env)
    eval_env.reset(seed=a.seed + 1000)
    model = SAC(
        "MlpPolicy",
        env,
        learning_rate=a.learning_rate,
        learning_starts=a.learning_starts,
        seed=a.seed,
        device="cpu",
    )
    start = time.perf_counter()
    evaluations = []
    done = 0
    while done < a.steps:
        chunk = min(a.eval_every, a.steps - done)
        model.learn(total_timesteps=chunk, reset_num_timesteps=False)
        done += chunk
        mean, _ = evaluate_policy(
            model, eval_env, n_eval_episodes=a.eval_episodes, deterministic=True
        )
        evaluations.append([done, float(mean)])
    print(json.dumps({
        "env": a.env,
        "seed": a.seed,
        "evaluations": evaluations,
        "seconds": time.perf_counter() - start,
    }))


if __name__ == "__main__":
    main()
