"""Wall time of one sb3-contrib TRPO update, for `arcrl bench trpo` to be compared against.

Same batches as `arcrl bench trpo`: nav2d (100 x 50 samples, input 4, action 2) and Ant
(250 x 200 samples, input 30, action 8); policy mean 150-100-50 tanh, value 64-64 tanh fitted with
5 epochs of 256-sample Adam minibatches, 10 CG iterations, 10 line-search steps, torch on 2 threads.
Only `model.train()` (gradient, CG, line search, value fit) is timed, not the rollout.

Usage: python deploy/bench/sb3_trpo.py [--repeats 5]   (needs `pip install sb3-contrib`)
Prints one JSON object per batch: batch, samples, iteration_ms (median), threads.
"""
import argparse, json, statistics, time

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import TRPO


class Box(gym.Env):
    """Random observations; only the shapes matter for the update's cost."""

    def __init__(self, obs_dim, act_dim, horizon):
        self.observation_space = gym.spaces.Box(-1, 1, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (act_dim,), np.float32)
        self.horizon, self.t = horizon, 0

    def reset(self, seed=None, options=None):
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, a):
        self.t += 1
        return self.observation_space.sample(), float(np.random.randn()), False, self.t >= self.horizon, {}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(2)
    for name, n_traj, steps, obs, act in [("nav2d", 100, 50, 4, 2), ("ant", 250, 200, 30, 8)]:
        n = n_traj * steps
        model = TRPO(
            "MlpPolicy", Box(obs, act, steps), n_steps=n, batch_size=256, n_critic_updates=5,
            cg_max_steps=10, line_search_max_iter=10, target_kl=0.01, learning_rate=1e-3, device="cpu",
            policy_kwargs=dict(net_arch=dict(pi=[150, 100, 50], vf=[64, 64]), activation_fn=torch.nn.Tanh),
        )
        times = []
        train = model.train

        def timed():
            t = time.perf_counter()
            train()
            times.append((time.perf_counter() - t) * 1e3)

        model.train = timed
        model.learn(total_timesteps=n * (args.repeats + 1))
        ms = statistics.median(times[1:])
        print(json.dumps({"batch": name, "samples": n, "iteration_ms": ms, "threads": 2, "repeats": len(times) - 1}))


if __name__ == "__main__":
    main()
