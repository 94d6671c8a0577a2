#!/usr/bin/env bash
# The soak test at a large scale on a release build, then the fuzz tests of
# the mesh and solver-output readers with many inputs.
#
#   deploy/soak.sh [SCALE] [FUZZ_CASES]
#
# SCALE       COSMA_SOAK_SCALE of tests/soak.rs (default 4: 16 runs of 4
#             steps, 4,000 stalled connections, 64 slow readers, 200 API
#             clients, bad files of every kind, a 128 MB file against a
#             64 MB per-file limit)
# FUZZ_CASES  inputs per fuzz test (default 100000)
#
# The other COSMA_SOAK_* variables of tests/soak.rs pass through (say
# COSMA_SOAK_STALLED=10000). The soak prints one summary line (/health
# p50/p99/max, answers 200 and 503, the daemon's peak memory against its
# bound) and fails listing every check that did not hold; the fuzz part
# prints the inputs tried and the panics (a panic fails its test).
set -euo pipefail
cd "$(dirname "$0")/.."

scale=${1:-4}
cases=${2:-100000}
export COSMA_SOAK_SCALE=$scale
export COSMA_SOAK_MAX_FILE_MB=${COSMA_SOAK_MAX_FILE_MB:-64}
# Thousands of held connections need as many file descriptors (the test
# caps the stalled connections to the limit it finds and says so).
ulimit -n "$(ulimit -Hn)" 2>/dev/null || echo "soak: cannot raise the open-file limit ($(ulimit -n))" >&2
echo "soak: scale $scale, open-file limit $(ulimit -n); fuzz: $cases inputs per test" >&2

cargo test --release --locked --test soak -- --nocapture

log=$(mktemp)
trap 'rm -f "$log"' EXIT
status=0
PROPTEST_CASES=$cases cargo test --release --locked --test mesh_io_fuzz --test solver_io_fuzz -- --nocapture \
    2>&1 | tee "$log" || status=$?
tried=$(awk '/ inputs tried, panics: 0$/ { n += $2; t += 1 } END { printf "%d inputs tried in %d property tests", n, t }' "$log")
failed=$(grep -c "^test .* FAILED$" "$log" || true)
echo "fuzz: $tried, panics: $failed (failed tests)"
exit "$status"
