"""Speed of the Python package against arcrl's own Rust numbers, measured in the same run.

1. Environment steps per second of ``arcrl.vector_env`` (256 environments, random actions,
   resets included) against ``arcrl bench envs`` (the same environment on one core), for nav2d
   (where per-step overhead dominates) and the Ant (where physics does). Rounds alternate the
   Rust bench, the vector env on one thread and on every core, so that the ratios compare numbers
   taken under the same load; each ratio is the median of its rounds.
2. The φ round trip of ``PhiClient.query`` from Python against the Rust client's own round trip
   (``PhiClient.rust_round_trips``, timed in Rust), same client, same server, alternating rounds:
   a representation server started here in serve-only mode on a shipped source's φ.

Prints one JSON object. Run it on an otherwise idle machine:

    python deploy/python/bench/bench.py [--rounds 5] [--seconds 2] [--arcrl target/release/arcrl]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median

import numpy as np

import arcrl

ROOT = Path(__file__).resolve().parents[3]
ENVS = [
    # (gymnasium id, arcrl bench envs name, the ratio aimed at)
    ("arcrl/Nav2dWall-v0", "nav2d-wall", 0.3),
    ("arcrl/AntGoal-v0", "ant", 0.8),
]
PHI_SOURCE, PHI_PRESET = "ant-5m", "shaping-ant"
PHI_BATCHES = [1, 256, 4096]


def find_arcrl(given: str | None) -> Path:
    for p in [given, os.environ.get("ARCRL_BIN"), ROOT / "target/release/arcrl", ROOT / "target/debug/arcrl-under-test"]:
        if p and Path(p).is_file():
            return Path(p)
    sys.exit("no arcrl executable: build it (cargo build --release) or pass --arcrl")


def rust_steps(exe: Path, env: str, seconds: float) -> float:
    out = subprocess.run(
        [str(exe), "bench", "envs", "--json", "--only", env, "--seconds", str(seconds)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])["steps_per_sec"]


def python_steps(env_id: str, num_envs: int, seconds: float, threads: int | None) -> float:
    envs = arcrl.vector_env(env_id, num_envs, seed=0, threads=threads)
    envs.reset()
    rng = np.random.default_rng(0)
    low, high = envs.single_action_space.low, envs.single_action_space.high
    # Drawn before timing: arcrl bench envs draws its actions with a generator that costs
    # nothing beside a step.
    pool = [rng.uniform(low, high, (num_envs, len(low))).astype(np.float32) for _ in range(16)]
    for a in pool[:4]:
        envs.step(a)  # warm-up, and the threading decision
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in pool:
            envs.step(a)
        steps += len(pool) * num_envs
    return steps / (time.perf_counter() - start)


def bench_envs(exe: Path, rounds: int, seconds: float, num_envs: int) -> list[dict]:
    results = []
    for env_id, name, goal in ENVS:
        rows = []
        for _ in range(rounds):
            rust = rust_steps(exe, name, seconds)
            one = python_steps(env_id, num_envs, seconds, threads=1)
            every = python_steps(env_id, num_envs, seconds, threads=None)
            rows.append({"rust": rust, "python_1_thread": one, "python_all_threads": every})
        ratio_one = median(r["python_1_thread"] / r["rust"] for r in rows)
        ratio_all = median(r["python_all_threads"] / r["rust"] for r in rows)
        results.append(
            {
                "env": name,
                "id": env_id,
                "num_envs": num_envs,
                "rust_steps_per_sec": median(r["rust"] for r in rows),
                "python_steps_per_sec_1_thread": median(r["python_1_thread"] for r in rows),
                "python_steps_per_sec_all_threads": median(r["python_all_threads"] for r in rows),
                "ratio_1_thread": ratio_one,
                "ratio_all_threads": ratio_all,
                "goal": goal,
                "meets_goal_on_one_thread": ratio_one >= goal,
                "rounds": rows,
            }
        )
    return results


def start_server(exe: Path, where: Path) -> tuple[subprocess.Popen, Path]:
    """A serve-only representation server on the shipped source's φ, alone (no learner, no
    actors): the φ service is all that runs."""
    run = where / "run"
    (run / "checkpoints").mkdir(parents=True)
    shutil.copy(ROOT / "deploy/pretrained" / PHI_SOURCE / "checkpoints/phi.safetensors", run / "checkpoints")
    prefix = f"pybench{os.getpid()}_"
    (run / "config.toml").write_text(
        f'extends = "{PHI_PRESET}"\n\n[repr]\nserve_only = true\nmax_request_states = {max(PHI_BATCHES)}\n\n'
        f'[pipeline]\nprefix = "{prefix}"\n'
    )
    log = open(where / "repserver.log", "w")
    server = subprocess.Popen(
        [str(exe), "repserver", "--config", str(run / "config.toml"), "--run-dir", str(run)],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    return server, run


def bench_phi(exe: Path, rounds: int, seconds: float) -> list[dict]:
    with tempfile.TemporaryDirectory() as tmp:
        server, run = start_server(exe, Path(tmp))
        try:
            client = arcrl.PhiClient(str(run), timeout=10, connect_timeout=60)
            rng = np.random.default_rng(1)
            results = []
            for batch in PHI_BATCHES:
                states = rng.uniform(-1, 1, (batch, client.input_dim)).astype(np.float32)
                for _ in range(20):
                    client.query(states)  # warm-up: segments sized, caches hot
                py_times, rust_times = [], []
                for _ in range(rounds):
                    # As many requests from Python as fit in the slice, then as many by the Rust
                    # client.
                    start, k = time.perf_counter(), 0
                    while time.perf_counter() - start < seconds / 2:
                        t = time.perf_counter()
                        client.query(states)
                        py_times.append(time.perf_counter() - t)
                        k += 1
                    rust_times += client.rust_round_trips(states, k)
                py_us, rust_us = median(py_times) * 1e6, median(rust_times) * 1e6
                results.append(
                    {
                        "batch": batch,
                        "state_dim": client.input_dim,
                        "python_p50_us": py_us,
                        "rust_p50_us": rust_us,
                        "ratio": rust_us / py_us,
                        "python_adds_us": py_us - rust_us,
                        "requests": [len(py_times), len(rust_times)],
                    }
                )
            client.close()
            return results
        finally:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(20)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()


def busy_processes() -> list[str]:
    """Other arcrl processes on this host: their load makes every number here low."""
    out = subprocess.run(["pgrep", "-fa", "arcrl"], capture_output=True, text=True).stdout.splitlines()
    me = str(os.getpid())
    return [line for line in out if not line.startswith(me + " ") and "bench.py" not in line]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arcrl", help="the arcrl executable (default: target/release/arcrl)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=2.0, help="seconds of each measurement in a round")
    ap.add_argument("--num-envs", type=int, default=256)
    args = ap.parse_args()
    exe = find_arcrl(args.arcrl)
    busy = busy_processes()
    if busy:
        print(f"warning: {len(busy)} other arcrl processes are running; the numbers will be low", file=sys.stderr)
    report = {
        "arcrl": str(exe),
        "cores": os.cpu_count(),
        "other_arcrl_processes": len(busy),
        "envs": bench_envs(exe, args.rounds, args.seconds, args.num_envs),
        "phi": bench_phi(exe, args.rounds, args.seconds),
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
