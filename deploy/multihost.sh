#!/usr/bin/env bash
# One run across several hosts: the learner (and its representation server and local actors) on
# the first host of HOSTS_FILE, `arcrl join` with that host's actor count on each other host, all
# connected by the run's Zenoh bridge (TCP). Hosts are reached with ssh (key-based, no prompt);
# the name `localhost` runs on this machine without ssh, so the script can be tried on one host.
#
# Usage: deploy/multihost.sh HOSTS_FILE PRESET [arguments for `arcrl up` ...]
#   HOSTS_FILE: one `<host> <actors>` per line (# comments allowed); the first line is the learner's.
# Environment:
#   ARCRL_DIR  the repository on every host (default: this one's path), built with
#              `cargo build --release -p arcrl-deploy`
#   PORT       the bridge's TCP port on the learner's host (default 7447)
#   RUN_DIR    the run directory on every host (default runs/<preset>-multihost-<time>; joiners
#              write to <RUN_DIR>-join-<host>-<n>)
#   SECURE_DIR a directory, at the same path on every host, that secures the link with TLS and
#              user/password: ca.pem (the CA) everywhere; on the learner's host also hub.pem and
#              hub.key (its certificate, naming the learner host as written in HOSTS_FILE, and key)
#              and users (`user:password` lines); on the other hosts password (ARCRL_USER's password)
#   ARCRL_USER the user the joiners authenticate as (default arcrl)
# A learner host other than localhost listens on all its interfaces (the run is then reachable
# from the network: the script sets pipeline.listen_beyond_loopback=true for it). The joiners end
# by themselves when the learner finishes; Ctrl-C stops every host's part.
set -euo pipefail
if [[ $# -lt 2 ]]; then
    sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
hosts_file=$1 preset=$2
shift 2
here=$(cd "$(dirname "$0")/.." && pwd)
dir=${ARCRL_DIR:-$here}
port=${PORT:-7447}
run_dir=${RUN_DIR:-runs/$preset-multihost-$(date +%s)}
mapfile -t lines < <(grep -v '^\s*\(#\|$\)' "$hosts_file")
if [[ ${#lines[@]} -lt 1 ]]; then
    echo "multihost: $hosts_file lists no host" >&2
    exit 2
fi
on() { # on HOST COMMAND...: run in the repository on HOST
    local host=$1
    shift
    if [[ $host == localhost ]]; then
        (cd "$dir" && exec "$@")
    else
        ssh -o BatchMode=yes "$host" "cd $(printf %q "$dir") && $(printf '%q ' "$@")"
    fi
}
read -r learner learner_actors <<<"${lines[0]}"
if [[ $learner == localhost ]]; then
    listen=(--listen "tcp/127.0.0.1:$port" --set pipeline.deterministic=false)
    endpoint="tcp/127.0.0.1:$port"
else
    listen=(--listen "tcp/0.0.0.0:$port" --set pipeline.listen_beyond_loopback=true --set pipeline.deterministic=false)
    endpoint="tcp/$learner:$port"
fi
secure=() join_secure=()
if [[ -n ${SECURE_DIR:-} ]]; then
    listen=("${listen[@]/#tcp\//tls/}")
    endpoint="tls/${endpoint#tcp/}"
    secure=(--set "pipeline.tls_certificate=\"$SECURE_DIR/hub.pem\""
        --set "pipeline.tls_private_key=\"$SECURE_DIR/hub.key\""
        --set "pipeline.auth_dictionary=\"$SECURE_DIR/users\"")
    join_secure=(--tls-root-ca "$SECURE_DIR/ca.pem" --user "${ARCRL_USER:-arcrl}"
        --password-file "$SECURE_DIR/password")
fi
pids=()
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT INT TERM
on "$learner" ./target/release/arcrl up "$preset" --actors "${learner_actors:-1}" --run-dir "$run_dir" \
    "${listen[@]}" "${secure[@]}" "$@" &
learner_pid=$!
for i in "${!lines[@]}"; do
    [[ $i -eq 0 ]] && continue
    read -r host actors <<<"${lines[$i]}"
    on "$host" ./target/release/arcrl join "$endpoint" --actors "${actors:-1}" \
        --run-dir "$run_dir-join-$host-$i" "${join_secure[@]}" &
    pids+=($!)
done
status=0
wait "$learner_pid" || status=$?
for p in "${pids[@]}"; do wait "$p" || status=$?; done
trap - EXIT INT TERM
echo "multihost: learner's run directory $run_dir on $learner (exit $status)"
exit "$status"
