"""Reach-while-avoid on the car (``arcrl/WheeledReachAvoid-v0``, the ``features-wheeled`` task)
learned by sb3-contrib's TRPO or stable-baselines3's PPO on a shipped source's φ, beside arcrl's
own TRPO learner on the same task, each run once with the same seed and step budget.

Two uses of φ, as in the paper:
- ``--use features`` (default): the policy sees only φ(s) of the source's frozen φ
  (:class:`arcrl.PhiObservation`), the task's own reward; arcrl's side is
  ``arcrl up features-wheeled``;
- ``--use shaping --alpha A``: the policy sees the state, the reward is r − α‖φ(s′) − φ(g)‖
  (:class:`arcrl.PhiShaping`); arcrl's side is ``features-wheeled`` with ``policy_input = "state"``
  and ``shaping.alpha = A``.

Both sides are evaluated as arcrl evaluates: 20 episodes of the mean action every 50 000 steps;
success = the goal reached at some step, clean = reached without entering the disc, the final
distance between the car and the goal. The summary is the mean of the last three evaluations.
Needs torch, stable-baselines3 and sb3-contrib (not in CI):

    pip install ./deploy/python stable-baselines3 sb3-contrib
    cargo build --release
    python deploy/python/examples/reach_avoid_sb3.py --algo trpo --steps 500000 --seed 0 \\
        --arcrl target/release/arcrl --out reach_avoid_sb3.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import arcrl

ENV_ID = "arcrl/WheeledReachAvoid-v0"
PRESET = "features-wheeled"
# features-wheeled's batch: 50 trajectories of 100 steps an iteration.
STEPS_PER_ITERATION = 50 * 100
ROOT = Path(__file__).resolve().parents[3]


def make_env(phi, use: str, alpha: float) -> gym.Env:
    env = gym.make(ENV_ID)
    if use == "features":
        return arcrl.PhiObservation(env, phi)
    return arcrl.PhiShaping(env, phi, alpha=alpha)


def evaluate(model, phi, use: str, alpha: float, episodes: int, seed: int) -> dict:
    """arcrl's evaluation of the mean action: success, clean success, task return, final distance."""
    env = make_env(phi, use, alpha)
    goal_xy = env.unwrapped.goal[:2]
    success = clean = 0
    returns, distances = [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + k)
        reached = entered = False
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += info.get("task_reward", reward)
            reached |= info["is_success"]
            entered |= info["in_forbidden"]
            done = terminated or truncated
        success += reached
        clean += reached and not entered
        returns.append(total)
        distances.append(float(np.hypot(*(env.unwrapped.state[:2] - goal_xy))))
    return {
        "success": success / episodes,
        "clean_success": clean / episodes,
        "return": float(np.mean(returns)),
        "final_distance": float(np.mean(distances)),
    }


def run_sb3(args, phi) -> list[dict]:
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    if args.algo == "trpo":
        from sb3_contrib import TRPO as Algo
    else:
        from stable_baselines3 import PPO as Algo

    venv = make_vec_env(lambda: make_env(phi, args.use, args.alpha), n_envs=args.n_envs, seed=args.seed)
    # arcrl's policy: a 2 × 50 mean MLP and a state-independent σ (sb3's default Gaussian head).
    policy_kwargs = {"net_arch": {"pi": [50, 50], "vf": [64, 64]}}
    extra = {"n_steps": STEPS_PER_ITERATION // args.n_envs, "batch_size": 128} if args.algo == "trpo" else {}
    model = Algo("MlpPolicy", venv, policy_kwargs=policy_kwargs, seed=args.seed, verbose=0, **extra)
    evals: list[dict] = []

    class Every(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps // args.eval_every >= len(evals):
                e = evaluate(self.model, phi, args.use, args.alpha, args.eval_episodes, args.seed)
                e["steps"] = self.num_timesteps
                e["time_s"] = time.time() - start
                evals.append(e)
                print(json.dumps({"side": args.algo, **e}), flush=True)
            return True

    start = time.time()
    model.learn(total_timesteps=args.steps, callback=Every())
    e = evaluate(model, phi, args.use, args.alpha, args.eval_episodes, args.seed)
    evals.append({**e, "steps": args.steps, "time_s": time.time() - start})
    return evals


def run_arcrl(args) -> list[dict]:
    iterations = max(1, args.steps // STEPS_PER_ITERATION)
    every = max(1, args.eval_every // STEPS_PER_ITERATION)
    sets = [f"seed={args.seed}", f"iterations={iterations}", f"eval_every={every}", f"downstream.representation={args.method}"]
    if args.use == "shaping":
        sets += ['policy_input="state"', f"shaping.alpha={args.alpha}", 'shaping.with="phi"']
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        cmd = [args.arcrl, "up", PRESET, "--quiet", "--run-dir", str(run), "--phi-from", args.source_dir]
        for s in sets:
            cmd += ["--set", s]
        start = time.time()
        subprocess.run(cmd, check=True)
        took = time.time() - start
        evals = []
        for line in (run / "metrics.jsonl").read_text().splitlines():
            r = json.loads(line)
            if r.get("process") == "learner" and r.get("kind") == "iteration" and "eval_success_rate" in r:
                evals.append(
                    {
                        "steps": r["iteration"] * STEPS_PER_ITERATION,
                        "success": r["eval_success_rate"],
                        "clean_success": r.get("eval_clean_success_rate"),
                        "return": r["eval_return_mean"],
                        "final_distance": r.get("eval_final_distance"),
                    }
                )
        for e in evals:
            print(json.dumps({"side": "arcrl", **e}), flush=True)
        if evals:
            evals[-1]["time_s"] = took
        return evals


def final(evals: list[dict]) -> dict:
    """The mean of the last three evaluations, as arcrl's experiment reports score a run."""
    last = evals[-3:]
    keys = ["success", "clean_success", "return", "final_distance"]
    return {k: float(np.mean([e[k] for e in last if e.get(k) is not None])) for k in keys if any(e.get(k) is not None for e in last)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algo", choices=["trpo", "ppo"], default="trpo")
    ap.add_argument("--use", choices=["features", "shaping"], default="features")
    ap.add_argument("--alpha", type=float, default=1.0, help="shaping weight (--use shaping)")
    ap.add_argument("--source", default="wheeled", help="a shipped source or a run directory")
    ap.add_argument("--method", default="arc")
    ap.add_argument("--steps", type=int, default=500_000, help="features-wheeled's 100 iterations × 5000 steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-envs", type=int, default=4)
    ap.add_argument("--eval-every", type=int, default=50_000)
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--arcrl", help="the arcrl executable: also run arcrl's own learner on the task")
    ap.add_argument("--out", help="write the results as JSON here")
    args = ap.parse_args()
    phi = arcrl.load_phi(args.source, args.method)
    args.source_dir = phi.source
    print(f"{ENV_ID}: the policy {'sees φ(s)' if args.use == 'features' else 'is shaped by φ'} of {phi}", file=sys.stderr)
    report = {"task": ENV_ID, "use": args.use, "source": phi.source, "method": args.method, "seed": args.seed, "steps": args.steps}
    sb3 = run_sb3(args, phi)
    report[args.algo] = {"final": final(sb3), "evaluations": sb3}
    if args.arcrl:
        ours = run_arcrl(args)
        report["arcrl"] = {"final": final(ours), "evaluations": ours}
    print(json.dumps({k: v["final"] for k, v in report.items() if isinstance(v, dict) and "final" in v}, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
