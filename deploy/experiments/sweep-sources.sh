#!/usr/bin/env bash
# The candidate sources of the appendix's sweep (its section E): every representation fitted at
# every latent width (stage `widths`, the objectives' weights at 1; ARC also on the √-normalised
# target), then each weighted objective at
# its chosen width with β (and slowness' α) ∈ {1/16, 1/4, 4, 16} (stage `weights`; 1 is the width
# stage's), each once on the same 500 fresh trajectories of the GCP (`arcrl source`). The
# experiment files select-<env>-*.toml then run the shaping task on each candidate.
#   deploy/experiments/sweep-sources.sh widths  <gcp run> <out dir> <width>...
#   deploy/experiments/sweep-sources.sh weights <gcp run> <out dir> vae=<width> slowness=<width> inverse=<width>
# A candidate whose summary.json exists is kept, so an interrupted sweep resumes where it stopped.
# ARCRL names the executable (default ./target/release/arcrl).
set -euo pipefail
arcrl=${ARCRL:-./target/release/arcrl}
usage="usage: $0 widths|weights <gcp run> <out dir> ..."
[ $# -ge 4 ] || { echo "$usage" >&2; exit 2; }
stage=$1 run=$2 out=$3
shift 3
candidate() {
  local name=$1
  shift
  if [ -f "$out/$name/summary.json" ]; then
    echo "$out/$name: made already"
    return
  fi
  rm -rf "${out:?}/$name"
  "$arcrl" source "$run" --out "$out/$name" "$@"
}
case $stage in
  widths)
    for method in arc vae slowness predictive inverse; do
      for width in "$@"; do
        candidate "$method-w$width" --methods "$method" --set "repr.latent_dim=$width"
      done
    done
    # ARC on √D_act divided by its mean (the 2-D presets' target) beside the paper's D_act.
    for width in "$@"; do
      candidate "arc-sqrt-w$width" --methods arc --set "repr.latent_dim=$width" \
        --set 'repr.dact_target="sqrt"' --set 'repr.dact_normalise="mean"'
    done
    ;;
  weights)
    for choice in "$@"; do
      method=${choice%%=*} width=${choice#*=}
      case $method in
        vae) keys="repr.vae_beta" ;;
        slowness) keys="repr.vae_beta repr.slowness_alpha" ;;
        inverse) keys="repr.inverse_forward_beta" ;;
        *) echo "$choice: only vae, slowness and inverse have weights to sweep" >&2; exit 2 ;;
      esac
      for key in $keys; do
        for value in 0.0625 0.25 4 16; do
          candidate "$method-w$width-${key#repr.}$value" --methods "$method" \
            --set "repr.latent_dim=$width" --set "$method:$key=$value"
        done
      done
    done
    ;;
  *) echo "$usage" >&2; exit 2 ;;
esac
