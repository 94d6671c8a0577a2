#!/usr/bin/env bash
# Sweeps generated crash campaigns through `cosma analyze` and prints, per
# campaign and model, what was found against the generator's truth: the
# rail must split into its branches (ARI >= 0.95, region patches >= 0.9,
# >= 90 % of far patches <= 0.7) and the crossmember, which never branches,
# must stay one branch. This is the check behind the analysis targets; it
# takes a few minutes per seed and model on 2 cores. Every model is judged
# on the same campaigns, and the last line per model is its branch quality.
# Campaigns meshed at another density than the generator's default
# (VERTICES) or with three branches (BRANCHES=3) are geometry a model
# trained on the generator's default rails has not seen.
#
#   examples/sweep-branches.sh [SEEDS] [RUN COUNTS] [STEPS]
#   examples/sweep-branches.sh "30 31 32 33 34 35" "12 20 40" 20
#   MODELS="models/gallop-r4.safetensors" VERTICES=3000 BRANCHES=3 examples/sweep-branches.sh "40 41 42 43 44" 20
set -euo pipefail
seeds=${1:-"30 31 32 33 34 35"}
counts=${2:-"12 20 40"}
steps=${3:-20}
cosma=${COSMA:-target/release/cosma}
models=${MODELS:-${MODEL:-"models/crash-r4.safetensors models/gallop-r4.safetensors"}}
vertices=${VERTICES:-5000}
branches=${BRANCHES:-2}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
summary=""
for model in $models; do
fail=0
total=0
for seed in $seeds; do
  for runs in $counts; do
    total=$((total + 1))
    "$cosma" example crash --runs "$runs" --steps "$steps" --seed "$seed" --vertices "$vertices" --branches "$branches" --out "$work/c" >/dev/null
    out=$("$cosma" analyze "$work/c" --model "$model" --out "$work/a")
    # The lines of one component's report: from its "== name:" header to
    # the next header.
    pick() { awk -v c="== $1:" -v p="$2" 'index($0, "== ") == 1 {f = (index($0, c) == 1)} f && index($0, p)' <<<"$out"; }
    rail=$(pick rail "truth:")
    rail_split=$(pick rail "branches (late")
    cross=$(pick crossmember "branches (late")
    echo "$(basename "$model"), seed $seed, $runs runs:"
    echo "  rail:$rail_split"
    echo "  rail:$rail"
    echo "  crossmember:$cross"
    ari=$(sed -n 's/.*ARI \([0-9.]*\).*/\1/p' <<<"$rail")
    low=$(sed -n 's/.*lowest score \([0-9.-]*\);.*/\1/p' <<<"$rail")
    far=$(sed -n 's/.*(\([0-9]*\) % at most 0.7).*/\1/p' <<<"$rail")
    xb=$(sed -n 's/.*late window [0-9]* %): \([0-9]*\).*/\1/p' <<<"$cross")
    ok=$(awk -v a="$ari" -v l="$low" -v f="$far" -v x="$xb" 'BEGIN{print (a>=0.95 && l>=0.9 && f>=90 && x==1) ? "ok" : "FAIL"}')
    echo "  => $ok"
    [ "$ok" = ok ] || fail=$((fail + 1))
    rm -rf "$work/c" "$work/a"
  done
done
line="$(basename "$model"): $((total - fail)) of $total campaigns meet the targets"
echo "$line"
summary="$summary$line"$'\n'
done
printf '%s' "$summary"
