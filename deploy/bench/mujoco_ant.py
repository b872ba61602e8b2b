"""Ant physics side by side: raw MuJoCo on gymnasium's ant.xml against `arcrl bench envs --only ant`.

Same protocol on both sides, one core each, run alternately in the same process tree: episodes of
200 control steps of uniform random actions in [-1, 1]^8, a reset at the start of each episode, a
control step = 5 physics steps of 10 ms (ant.xml's RK4 timestep, gymnasium's frame_skip). MuJoCo's
side is `mj_step` x 5 with `ctrl` set, no Python env wrapper, no observation building.

Usage: python deploy/bench/mujoco_ant.py [--arcrl target/release/arcrl] [--seconds 3] [--rounds 3]
(needs `pip install mujoco gymnasium`; gymnasium only for its ant.xml). Prints one JSON object:
the steps/s of each side per round, their means, and arcrl/MuJoCo as mean and sd of the per-round
ratios.
"""
import argparse, json, os, statistics, subprocess, time

import gymnasium
import mujoco
import numpy as np

HORIZON = 200
FRAMES = 5


def mujoco_rate(model, seconds, rng):
    data = mujoco.MjData(model)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        mujoco.mj_resetData(model, data)
        for _ in range(HORIZON):
            data.ctrl[:] = rng.uniform(-1.0, 1.0, model.nu)
            for _ in range(FRAMES):
                mujoco.mj_step(model, data)
        steps += HORIZON
    return steps / (time.perf_counter() - start)


def arcrl_rate(binary, seconds):
    out = subprocess.run(
        [binary, "bench", "envs", "--only", "ant", "--json", "--seconds", str(seconds)],
        check=True, capture_output=True, text=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])["steps_per_sec"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arcrl", default="target/release/arcrl")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    xml = os.path.join(os.path.dirname(gymnasium.__file__), "envs/mujoco/assets/ant.xml")
    model = mujoco.MjModel.from_xml_path(xml)
    assert abs(model.opt.timestep - 0.01) < 1e-9 and model.nu == 8, "unexpected ant.xml"
    rng = np.random.default_rng(0)
    rounds = []
    for _ in range(args.rounds):
        mj = mujoco_rate(model, args.seconds, rng)
        ours = arcrl_rate(args.arcrl, args.seconds)
        rounds.append({"mujoco_steps_per_sec": mj, "arcrl_steps_per_sec": ours, "ratio": ours / mj})
    ratios = [r["ratio"] for r in rounds]
    print(json.dumps({
        "mujoco_version": mujoco.__version__,
        "rounds": rounds,
        "mujoco_steps_per_sec": statistics.mean(r["mujoco_steps_per_sec"] for r in rounds),
        "arcrl_steps_per_sec": statistics.mean(r["arcrl_steps_per_sec"] for r in rounds),
        "ratio": statistics.mean(ratios),
        "ratio_sd": statistics.stdev(ratios) if len(ratios) > 1 else 0.0,
    }))


if __name__ == "__main__":
    main()
