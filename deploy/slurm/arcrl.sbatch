#!/usr/bin/env bash
# A Slurm job of one arcrl run: the learner (with its representation server and local actors) on
# the job's first node, `arcrl join` on every other node, connected by the run's Zenoh bridge.
# Submit from the repository (built with `cargo build --release -p arcrl-deploy` on a shared file
# system):
#   sbatch --nodes=4 deploy/slurm/arcrl.sbatch ant --set iterations=2000
# Environment (with sbatch --export): ACTORS_PER_NODE (default: the node's CPUs − 1 on joiners),
# LEARNER_ACTORS (default 1), PORT (default 7447), RUN_DIR (default runs/<preset>-slurm-<job id>).
# SECURE_DIR (on the shared file system): TLS and user/password, as in deploy/multihost.sh:
# ca.pem, hub.pem + hub.key (a certificate naming the first node as `scontrol show hostnames`
# prints it), users (`user:password` lines) and password (ARCRL_USER's, default arcrl).
# The bridge listens on all interfaces of the first node (pipeline.listen_beyond_loopback): keep
# the port inside the cluster's network.
#SBATCH --job-name=arcrl
#SBATCH --ntasks-per-node=1
#SBATCH --exclusive
#SBATCH --output=arcrl-%j.out
set -euo pipefail
preset=${1:?usage: sbatch [--nodes=N] deploy/slurm/arcrl.sbatch PRESET [arguments for arcrl up ...]}
shift
port=${PORT:-7447}
run_dir=${RUN_DIR:-runs/$preset-slurm-${SLURM_JOB_ID:-0}}
per_node=${ACTORS_PER_NODE:-$(( ${SLURM_CPUS_ON_NODE:-2} > 1 ? ${SLURM_CPUS_ON_NODE:-2} - 1 : 1 ))}
mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
learner=${nodes[0]}
scheme=tcp secure=() join_secure=()
if [[ -n ${SECURE_DIR:-} ]]; then
    scheme=tls
    secure=(--set "pipeline.tls_certificate=\"$SECURE_DIR/hub.pem\""
        --set "pipeline.tls_private_key=\"$SECURE_DIR/hub.key\""
        --set "pipeline.auth_dictionary=\"$SECURE_DIR/users\"")
    join_secure=(--tls-root-ca "$SECURE_DIR/ca.pem" --user "${ARCRL_USER:-arcrl}"
        --password-file "$SECURE_DIR/password")
fi
srun --nodes=1 --ntasks=1 -w "$learner" ./target/release/arcrl up "$preset" \
    --actors "${LEARNER_ACTORS:-1}" --run-dir "$run_dir" \
    --listen "$scheme/0.0.0.0:$port" --set pipeline.listen_beyond_loopback=true --set pipeline.deterministic=false "${secure[@]}" "$@" &
learner_pid=$!
joiners=()
for node in "${nodes[@]:1}"; do
    srun --nodes=1 --ntasks=1 -w "$node" ./target/release/arcrl join "$scheme/$learner:$port" \
        --actors "$per_node" --run-dir "$run_dir-join-$node" "${join_secure[@]}" &
    joiners+=($!)
done
status=0
wait "$learner_pid" || status=$?
for p in "${joiners[@]}"; do wait "$p" || true; done
echo "arcrl: run directory $run_dir on $learner"
exit "$status"
