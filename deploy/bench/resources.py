"""Resident memory, open files and shared-memory files of a run's processes over time.

Reads the `resources` records `arcrl up` writes once a minute into `<run>/metrics.jsonl` and prints
one JSON object: per process the resident memory (MiB) at the first sample after the warm-up and
at the last, its growth in percent and the range of its open files; the range of the run's
shared-memory and iceoryx2 files. A resumed run restarts the processes: each stretch of samples
between restarts is judged on its own, and the longest one is reported.

Usage: python deploy/bench/resources.py <run-dir> [--warmup-min 10]
"""
import argparse, json, os


def stretches(records):
    """Runs of consecutive samples of one `arcrl up` (a resume starts its samples at step 0 again)."""
    out, current = [], []
    for r in records:
        if current and r["step"] <= current[-1]["step"]:
            out.append(current)
            current = []
        current.append(r)
    if current:
        out.append(current)
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("run_dir")
    p.add_argument("--warmup-min", type=float, default=10.0)
    a = p.parse_args()
    recs = []
    with open(os.path.join(a.run_dir, "metrics.jsonl")) as f:
        for line in f:
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            if r.get("process") == "up" and r.get("kind") == "resources":
                recs.append(r)
    if not recs:
        raise SystemExit(f"{a.run_dir}: no `resources` records (written by `arcrl up` once a minute)")
    longest = max(stretches(recs), key=lambda s: s[-1]["time"] - s[0]["time"])
    t0 = longest[0]["time"]
    after = [r for r in longest if r["time"] - t0 >= 60 * a.warmup_min] or longest[-1:]
    first, last = after[0], after[-1]
    procs = {}
    for name in sorted(last["processes"]):
        if name not in first["processes"]:
            continue
        rss0 = first["processes"][name]["rss_kib"] / 1024
        rss1 = last["processes"][name]["rss_kib"] / 1024
        fds = [r["processes"][name]["fds"] for r in after if name in r["processes"]]
        procs[name] = {
            "rss_mib_after_warmup": round(rss0, 1),
            "rss_mib_last": round(rss1, 1),
            "rss_growth_pct": round(100 * (rss1 - rss0) / rss0, 2),
            "fds_min": min(fds),
            "fds_max": max(fds),
        }
    shm = [r["shm_files"] for r in after]
    print(json.dumps({
        "run_dir": a.run_dir,
        "samples": len(longest),
        "hours": round((longest[-1]["time"] - t0) / 3600, 2),
        "warmup_min": a.warmup_min,
        "processes": procs,
        "shm_files_min": min(shm),
        "shm_files_max": max(shm),
    }, indent=1))


if __name__ == "__main__":
    main()
