#!/usr/bin/env bash
# Regenerates the result tables' data and the figures in studies/figures/ that
# studies/README.md shows: runs both paper studies (about 2 min on a 2-core machine since session 16) and
# draws the comparison and metric figures with studies/plot.py, and writes the result tables
# (studies/tables.py, studies/lock_margin.py) into results/.
#   studies/make_figures.sh [SILODYN]     (default: build/bin/silodyn)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
silodyn="${1:-build/bin/silodyn}"
mkdir -p results studies/figures
"$silodyn" run studies/paper_braking.json -o results/paper-braking.h5 --progress none
"$silodyn" run studies/paper_lane_change.json -o results/paper-lane-change.h5 --progress none
for lc in LC1 LC2 LC3; do
  /usr/bin/python3 studies/plot.py results/paper-braking.h5 --no-per-case --cases "$lc-*" -o "results/plots-braking-$lc"
  cp "results/plots-braking-$lc/compare_braking.png" "studies/figures/braking-$lc.png"
done
/usr/bin/python3 studies/plot.py results/paper-braking.h5 --no-per-case -o results/plots-braking
cp results/plots-braking/metrics.png studies/figures/braking-metrics.png
for v in v20 v15; do
  /usr/bin/python3 studies/plot.py results/paper-lane-change.h5 --no-per-case --cases "$v-*" -o "results/plots-lane-$v"
  cp "results/plots-lane-$v/compare_lane_change.png" "studies/figures/lane-change-$v.png"
done
/usr/bin/python3 studies/plot.py results/paper-lane-change.h5 --no-per-case -o results/plots-lane
cp results/plots-lane/metrics.png studies/figures/lane-change-metrics.png
# the result tables of studies/README.md
/usr/bin/python3 studies/tables.py results/paper-braking.h5 > results/paper-braking-table.md
/usr/bin/python3 studies/tables.py results/paper-lane-change.h5 > results/paper-lane-change-table.md
/usr/bin/python3 studies/lock_margin.py results/paper-braking.h5 --cases 'LC3-*' > results/paper-braking-lock-margin.md
echo "tables in results/paper-braking-table.md, results/paper-lane-change-table.md, results/paper-braking-lock-margin.md"
echo "figures in studies/figures/"
