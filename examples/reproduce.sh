#!/usr/bin/env bash
# One-command reproduction of the paper's pipeline:
#   train a PPO and an L-PPO pool on colon3, evaluate them on colon0..3 (Table I),
#   verify and select them (Table II), and write the HTML report with the learning curves.
#
#   examples/reproduce.sh [--full] [-n POLICIES_PER_ALGO] [-o OUT_DIR] [-t TIMEOUT] [-w WORKERS] [-s TIMESTEPS]
#
# Defaults: 8 policies per algorithm (a few minutes on 2 cores), out/reproduce.
# --full: the paper's scale, 300 PPO + 300 L-PPO (out/reproduce_full unless -o is given).
# Re-running resumes: finished seeds are skipped and verified pairs come from the results store.
# Exit 0 when the pipeline ran (whether or not a completely safe policy was found), non-zero on errors.
set -euo pipefail

n=8; out=out/reproduce; timeout=60; workers=$(nproc 2>/dev/null || echo 2); steps=""
if [[ "${1:-}" == "--full" ]]; then n=300; out=out/reproduce_full; shift; fi
while getopts "n:o:t:w:s:" opt; do
  case $opt in
    n) n=$OPTARG ;; o) out=$OPTARG ;; t) timeout=$OPTARG ;; w) workers=$OPTARG ;;
    s) steps="--total-timesteps $OPTARG" ;;
    *) sed -n 2,11p "$0"; exit 2 ;;
  esac
done
seeds="0-$((n - 1))"

for algo in ppo lppo; do
  # shellcheck disable=SC2086
  colonverify train --algo "$algo" --colon colon3 --seeds "$seeds" -o "$out/pool/$algo" --workers "$workers" \
    --cost-limit 500 $steps  # the paper's threshold (the default, 25, binds in this simulator)
done
colonverify eval "$out/pool" --colon colon0,colon1,colon2,colon3 --episodes 20 --csv "$out/eval.csv" \
  --curves "$out/learning_curves.png"
set +e
colonverify select "$out/pool" --timeout "$timeout" --workers "$workers" --eval-csv "$out/eval.csv" \
  --report "$out/report" --csv "$out/selection.csv" --export-safe "$out/safe"
code=$?
set -e
# select: 0 safe models found, 1 none found (a result, not a failure), 3 some answer undecided
if [[ $code -ne 0 && $code -ne 1 && $code -ne 3 ]]; then exit "$code"; fi
echo "tables: $out/report/table1.csv $out/report/table2.csv"
