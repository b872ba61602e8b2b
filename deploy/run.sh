#!/usr/bin/env bash
# The README's run command: builds arcrl and trains the 2-D wall goal-conditioned policy with the
# paper's settings (200 iterations × 100 trajectories × 50 steps, ~1 minute on 2 cores), in one
# process for now; metrics.jsonl, config.toml and the final policy land in runs/<preset>-<time>/.
# Extra arguments go to `arcrl train`, e.g. ./deploy/run.sh --set iterations=50
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p arcrl-deploy
exec ./target/release/arcrl train nav2d-wall "$@"
