#!/usr/bin/env bash
# Many kill -9 trials on a bigger campaign, on a release build: the test
# tests/daemon_kill.rs::random_kills_during_a_campaign_change_nothing with
# more trials and a larger generated campaign than CI runs.
#
#   deploy/kill-trials.sh [TRIALS] [CAMPAIGN] [SEED]
#
# TRIALS   number of trials (default 100)
# CAMPAIGN small | big | RUNS,STEPS,VERTICES,SEED,FACES (default big: 12 runs
#          of 12 steps of a 3000-vertex rail on 80 patches)
# SEED     the kill schedule's seed (default: from the clock; printed, so a
#          failing schedule can be run again)
#
# Every kill is printed with its moment and where it landed (mid-ingest,
# mid-analysis, ...), and a summary line at the end; the test fails if any
# trial's store differs from an uninterrupted run's.
set -euo pipefail
cd "$(dirname "$0")/.."

trials=${1:-100}
campaign=${2:-big}
seed=${3:-$(date +%s)}
echo "kill trials: $trials trials, campaign $campaign, seed $seed" >&2
COSMA_KILL_TRIALS=$trials COSMA_KILL_CAMPAIGN=$campaign COSMA_KILL_SEED=$seed \
    cargo test --release --test daemon_kill random_kills_during_a_campaign_change_nothing -- --nocapture
