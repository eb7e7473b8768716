#!/usr/bin/env bash
# One-command reproduction of the paper's pipeline at laptop scale:
#   train a PPO and an L-PPO pool on colon3, evaluate them on colon0..3 (Table I),
#   verify and select them (Table II), and write the HTML report with the learning curves.
#
#   examples/reproduce.sh [-n POLICIES_PER_ALGO] [-o OUT_DIR] [-t TIMEOUT] [-w WORKERS] [-s TIMESTEPS]
#
# Defaults: 8 policies per algorithm (about 10 minutes of training on 2 cores), out/reproduce.
# Re-running resumes: finished seeds are skipped and verified pairs come from the results store.
# The paper trains 5000 policies and keeps the best 300: use e.g. -n 300 (and `--executor ray` on a cluster).
set -euo pipefail

n=8; out=out/reproduce; timeout=60; workers=$(nproc 2>/dev/null || echo 2); steps=""
while getopts "n:o:t:w:s:" opt; do
  case $opt in
    n) n=$OPTARG ;; o) out=$OPTARG ;; t) timeout=$OPTARG ;; w) workers=$OPTARG ;; s) steps="--total-timesteps $OPTARG" ;;
    *) sed -n 2,10p "$0"; exit 2 ;;
  esac
done
seeds="0-$((n - 1))"

for algo in ppo lppo; do
  # shellcheck disable=SC2086
  colonverify train --algo "$algo" --colon colon3 --seeds "$seeds" --out "$out/pool/$algo" --workers "$workers" \
    --cost-limit 500 $steps  # the paper's threshold (the default, 25, binds in this simulator)
done
colonverify eval "$out/pool" --colons colon0,colon1,colon2,colon3 --episodes 20 --csv "$out/eval.csv" \
  --plot "$out/learning_curves.png"
set +e
colonverify select "$out/pool" --timeout "$timeout" --workers "$workers" --eval-csv "$out/eval.csv" \
  --report "$out/report" --csv "$out/selection.csv" --export-safe "$out/safe"
code=$?
set -e
echo "report: $out/report/report.html"
exit $code
