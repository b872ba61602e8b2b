#!/usr/bin/env bash
# The README's run command: builds arcrl and runs its main job on the embedded defaults.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p arcrl-deploy
exec ./target/release/arcrl bench envs "$@"
