#!/usr/bin/env bash
# The README's run command: builds arcrl and trains the 2-D wall goal-conditioned policy with the
# paper's settings (200 iterations × 100 trajectories × 50 steps) across processes: one learner and
# two actor processes over iceoryx2 shared memory (`arcrl up`, ~45 s on 2 cores). metrics.jsonl,
# config.toml, logs/ and checkpoints/ land in runs/nav2d-wall-<time>/.
# Extra arguments go to `arcrl up`, e.g. ./deploy/run.sh --actors 4 --set iterations=50
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p arcrl-deploy
exec ./target/release/arcrl up nav2d-wall "$@"
