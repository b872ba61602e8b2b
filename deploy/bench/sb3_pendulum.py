"""TRPO sample efficiency side by side: sb3-contrib's TRPO against `arcrl train pendulum`.

Both train on Pendulum-v1 with sb3-contrib's tuned settings (rl-baselines3-zoo `trpo.yml`) and a plain
Gaussian policy (no gSDE): gamma 0.9, GAE lambda 0.95, about 2048 steps per update (sb3: 2 envs x
1024; arcrl: 10 episodes x 200), 15 critic epochs of 128-sample Adam minibatches at 1e-3, 15 CG
iterations, damping 0.1, max KL 0.01, 64-64 tanh networks. The `pendulum` preset carries these, with
sb3's orthogonal initialisation and one measured deviation, 50 critic epochs (see the preset).

Each side is evaluated with the policy's mean action after every update (sb3: `--eval-episodes`
episodes; arcrl: its `eval_episodes`), and each curve is interpolated linearly onto a grid of
environment steps, so that both are compared at equal steps although their updates fall at
slightly different step counts (2048 k against 2000 k).

Usage: python deploy/bench/sb3_pendulum.py [--arcrl target/release/arcrl] [--seeds 3]
       [--arcrl-seeds N] [--arcrl-first-seed S] [--steps 100000] [--grid 10000] [--eval-episodes 50]
       [--set KEY=VALUE ...] [--sb3-cache FILE]
(needs `pip install sb3-contrib`). `--set` passes a config override to `arcrl train` (to measure a
candidate); `--sb3-cache` keeps sb3-contrib's curves in FILE, reuses them and adds missing seeds (they
take ~3 min a seed here, arcrl's ~10 s). Prints one JSON object: per grid step, each side's mean
and sd over seeds, the difference arcrl - sb3 with its Welch t, and the mean of that difference over the
grid.
"""
import argparse, json, os, statistics, subprocess, tempfile

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import TRPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env


class EvalAfterUpdate(BaseCallback):
    """Evaluates the mean action at the start of each rollout, i.e. after each update."""

    def __init__(self, episodes, seed):
        super().__init__()
        self.episodes, self.env, self.seed, self.curve = episodes, gym.make("Pendulum-v1"), seed, []

    def _evaluate(self):
        total = 0.0
        for e in range(self.episodes):
            obs, _ = self.env.reset(seed=10_000 * self.seed + e)
            done = False
            while not done:
                action, _ = self.model.predict(obs, deterministic=True)
                obs, r, term, trunc, _ = self.env.step(action)
                total += r
                done = term or trunc
        self.curve.append((self.num_timesteps, total / self.episodes))

    def _on_rollout_start(self):
        self._evaluate()

    def _on_training_end(self):
        self._evaluate()

    def _on_step(self):
        return True


def sb3_curve(seed, steps, episodes):
    torch.manual_seed(seed)
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=seed)
    model = TRPO(
        "MlpPolicy", env, n_steps=1024, batch_size=128, gamma=0.9, gae_lambda=0.95, n_critic_updates=15,
        learning_rate=1e-3, cg_max_steps=15, cg_damping=0.1, target_kl=0.01, use_sde=False, seed=seed,
        device="cpu",
    )
    callback = EvalAfterUpdate(episodes, seed)
    model.learn(total_timesteps=steps, callback=callback)
    return callback.curve


def arcrl_curve(binary, seed, steps, overrides):
    with tempfile.TemporaryDirectory() as d:
        run = os.path.join(d, "run")
        iterations = steps // 2000
        subprocess.run(
            [binary, "train", "pendulum", "--quiet", "--run-dir", run, "--set", f"seed={seed}",
             "--set", f"iterations={iterations}", "--set", "eval_every=1"]
            + [a for o in overrides for a in ("--set", o)],
            check=True, capture_output=True,
        )
        curve = [(0, None)]
        with open(os.path.join(run, "metrics.jsonl")) as f:
            for line in f:
                r = json.loads(line)
                if r.get("kind") == "iteration" and "eval_return_mean" in r:
                    curve.append((r["env_steps"], r["eval_return_mean"]))
        return curve[1:]


def on_grid(curve, grid):
    xs, ys = zip(*curve)
    return [float(np.interp(g, xs, ys)) for g in grid]


def mean_sd(values):
    return statistics.mean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--arcrl", default="target/release/arcrl")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--arcrl-seeds", type=int, help="arcrl's seeds (default --seeds; ~10 s each)")
    ap.add_argument("--arcrl-first-seed", type=int, default=0,
                    help="arcrl's first seed (fresh seeds confirm a candidate chosen on others)")
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--grid", type=int, default=10_000)
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--sb3-cache")
    args = ap.parse_args()
    torch.set_num_threads(2)
    grid = list(range(args.grid, args.steps + 1, args.grid))
    # Seed s's curve is the same however many seeds are asked for: a cache of fewer seeds is
    # extended with the missing ones, one of more gives its first `--seeds`.
    key = {"steps": args.steps, "eval_episodes": args.eval_episodes}
    cached = {"key": key, "curves": []}
    if args.sb3_cache and os.path.exists(args.sb3_cache):
        with open(args.sb3_cache) as f:
            cached = json.load(f)
        held = {k: v for k, v in cached.get("key", {}).items() if k != "seeds"}
        if held != key:
            raise SystemExit(f"{args.sb3_cache} holds curves of {held}, not {key}")
        cached["key"] = key
    missing = range(len(cached["curves"]), args.seeds)
    for s in missing:
        cached["curves"].append(sb3_curve(s, args.steps, args.eval_episodes))
        if args.sb3_cache:
            with open(args.sb3_cache, "w") as f:
                json.dump(cached, f)
    sb3 = [on_grid(c, grid) for c in cached["curves"][: args.seeds]]
    arc_seeds = args.arcrl_seeds or args.seeds
    arc_range = range(args.arcrl_first_seed, args.arcrl_first_seed + arc_seeds)
    arc = [on_grid(arcrl_curve(args.arcrl, s, args.steps, args.overrides), grid) for s in arc_range]
    rows = []
    for k, g in enumerate(grid):
        (am, asd), (sm, ssd) = mean_sd([c[k] for c in arc]), mean_sd([c[k] for c in sb3])
        # Welch's t of the difference: whether a lead or a lag is more than the seeds' spread.
        se = (asd**2 / len(arc) + ssd**2 / len(sb3)) ** 0.5
        rows.append({"steps": g, "arcrl": [round(am, 1), round(asd, 1)], "sb3": [round(sm, 1), round(ssd, 1)],
                     "arcrl_minus_sb3": round(am - sm, 1), "welch_t": round((am - sm) / se, 2) if se > 0 else None})
    mean_diff = statistics.mean(r["arcrl_minus_sb3"] for r in rows)
    seeds = {"sb3": args.seeds, "arcrl": arc_seeds, "arcrl_first": args.arcrl_first_seed}
    print(json.dumps({"seeds": seeds, "eval": "mean action", "arcrl_set": args.overrides,
                      "mean_arcrl_minus_sb3": round(mean_diff, 1), "grid": rows}))


if __name__ == "__main__":
    main()
