#!/usr/bin/env bash
# The README's run command: builds arcrl, then trains the 2-D wall goal-conditioned policy (100
# trajectories × 50 steps per iteration as in the paper, 800 iterations where the paper has 200)
# and ARC interleaved, across processes: one learner, two actor processes and the representation
# server over iceoryx2 shared memory (`arcrl up`, about 3.5 minutes on 2 cores). Then draws the
# paper's figure 4 for the run (`arcrl figures`: ARC, VAE and state latent maps with the
# wall-separation number) and the learning curves (`arcrl plot`). Watch it live from another
# terminal: arcrl monitor <run-dir>.
# Everything lands in runs/nav2d-wall-<time>/: config.toml, metrics.jsonl, tensorboard/, logs/,
# checkpoints/ (learner, policy, φ), repr/dataset.safetensors, plots/latent_maps.png,
# plots/figure4.json and plots/{return,success,kl,entropy,lag,phi_loss,phi_fit}.png.
# Extra arguments go to `arcrl up`, e.g. ./deploy/run.sh --actors 4 --set iterations=50
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p arcrl-deploy
run_dir="runs/nav2d-wall-$(date +%s)"
./target/release/arcrl up nav2d-wall --run-dir "$run_dir" "$@"
./target/release/arcrl figures "$run_dir"
./target/release/arcrl plot "$run_dir"
echo "run directory: $run_dir (embed states with: ./target/release/arcrl embed $run_dir < states.csv)"
