#!/usr/bin/env bash
# Runs `cosma bench bus` against a throwaway nats-server: JetStream on a
# free loopback port with a temporary file store, stopped and removed at
# the end. Arguments go to the bench (e.g. --states 20000 --consumers 4).
#
#   deploy/nats/bench.sh [BENCH ARGS...]
#
# COSMA (default: `cosma` on PATH, else target/release/cosma) is the
# binary; the server is $COSMA_NATS_SERVER, else the one install.sh
# installs.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
cosma="${COSMA:-$(command -v cosma || echo "$here/../../target/release/cosma")}"
server="${COSMA_NATS_SERVER:-$("$here/install.sh")}"
port="$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
store="$(mktemp -d)"
"$server" -js -a 127.0.0.1 -p "$port" -sd "$store" >"$store.log" 2>&1 &
pid=$!
trap 'kill "$pid" 2>/dev/null; wait "$pid" 2>/dev/null; rm -rf "$store" "$store.log"' EXIT
for _ in $(seq 100); do
    if (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; then break; fi
    sleep 0.1
done
echo "$("$server" --version), file store in $store"
"$cosma" bench bus --url "nats://127.0.0.1:$port" "$@"
