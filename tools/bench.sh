#!/usr/bin/env bash
# Runs ria's benchmarks and PyTorch's on the same machine with the same thread count,
# case by case, and prints one table: case, ria median, PyTorch median, ratio
# ria/PyTorch (medians over ROUNDS rounds, default 3, with the range of the ratio); then the
# peak memory of each training step, measured in a process of its own for each side
# (the whole process's peak resident set: model, inputs, activations, gradients). The
# table's heading names the date, the commit, the CPU kind and the command line, and
# the machine's peak (benches/peak.rs) read before and after; GEMM-bound cases get their
# GFLOP/s and its share of that peak. FORMAT=markdown prints the table as
# docs/performance.md's rows.
#   PYTHON=/tmp/peer/bin/python RIA_THREADS=2 [ROUNDS=3] [FORMAT=markdown] tools/bench.sh [FILTER]
set -euo pipefail
cd "$(dirname "$0")/.."
threads=${RIA_THREADS:-2}
python=${PYTHON:-/tmp/peer/bin/python}
filter=${1:-}
rounds=${ROUNDS:-3}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
# The demo-epoch case trains on the demo's own data: 3000 generated frames of 128×224.
if [[ -z "$filter" || "demo train epoch b16 128x224 T36" == *"$filter"* ]]; then
  cargo run --release --quiet -- generate --out "$out/demo-data" --count 3000 --seed 2022 --size 128x224 --twins --vary-camera > /dev/null
  export RIA_BENCH_DEMO_DATA="$out/demo-data"
fi
# The explain cases read one 180×320 frame of the generator's (both sides the same file).
if [[ -z "$filter" || "mobilenet_v2 explain 1 frame 180x320 end to end" == *"$filter"* \
  || "resnet50 explain 1 frame 180x320 end to end" == *"$filter"* ]]; then
  cargo run --release --quiet -- generate --out "$out/explain-data" --count 10 --seed 7 --size 180x320 > /dev/null
  export RIA_BENCH_EXPLAIN_FRAME=$(ls "$out"/explain-data/lastframe/data/*.jpg | head -n 1)
fi
# The machines are shared and noisy, and their load drifts within minutes: each case runs
# in processes of its own, ria's and PyTorch's one after the other (which goes first
# alternating by case and round), and the whole list ROUNDS times; the table gives the
# medians over rounds and the median of the per-round ratios.
mapfile -t cases < <(RIA_BENCH_LIST=1 cargo bench --quiet --bench engine -- "$filter")
if (( ${#cases[@]} == 0 )); then
  echo "no benchmark case matches '$filter'" >&2
  exit 1
fi
# One case of one side (ria CASE ROUND, torch CASE ROUND), appended to that round's file:
# only the line of this case (a name may be part of another's).
ria() { RIA_THREADS=$threads cargo bench --quiet --bench engine -- "$1" \
  | awk -F'\t' -v c="$1" '$1 == c' >> "$out/ria.$2.tsv"; }
torch() { RIA_THREADS=$threads "$python" tools/bench_pytorch.py "$1" \
  | awk -F'\t' -v c="$1" '$1 == c' >> "$out/torch.$2.tsv"; }
# The machine's yardstick before and after the cases (benches/peak.rs): the table gives
# each GEMM-bound case's GFLOP/s as a share of the higher reading.
peak() { RIA_THREADS=$threads cargo bench --quiet --bench peak | awk -F'\t' -v t="$threads" \
  '$1 ~ (" " t " thread") { print $2 }' >> "$out/peak"; }
peak
for r in $(seq 1 "$rounds"); do
  : > "$out/ria.$r.tsv"
  : > "$out/torch.$r.tsv"
  for i in "${!cases[@]}"; do
    if (( (r + i) % 2 )); then
      ria "${cases[$i]}" "$r"; torch "${cases[$i]}" "$r"
    else
      torch "${cases[$i]}" "$r"; ria "${cases[$i]}" "$r"
    fi
  done
done
peak
# What a figure needs beside it: when, which code, which machine, which command.
cpu() { grep -m1 "^$1" /proc/cpuinfo | cut -d: -f2 | xargs; }
echo "$(date -u '+%Y-%m-%d %H:%M UTC'), commit $(git rev-parse --short HEAD)$(git diff --quiet HEAD || echo ' (with changes)')"
echo "CPU: $(cpu 'model name'), family $(cpu 'cpu family'), model $(cpu 'model'),"\
  "$(grep -qw avx512f /proc/cpuinfo && echo AVX-512 || echo 'no AVX-512'), $(nproc) cores"
echo "command: PYTHON=$python RIA_THREADS=$threads ROUNDS=$rounds tools/bench.sh${filter:+ \"$filter\"}"
if [[ -s "$out/peak" ]]; then
  echo "peak f32 FMA, $threads thread$( ((threads > 1)) && echo s): $(paste -sd' ' "$out/peak" | sed 's/ / before, /') after (GFLOP/s)"
else
  echo "peak f32 FMA: not measured (no AVX2 or AVX-512 unit)"
fi
FORMAT=${FORMAT:-text} python3 tools/bench_table.py "$out"
memory=()
for arch in mobilenet_v2 resnet50; do
  case="$arch train step b10 180x320 T34"
  if [[ -z "$filter" || "$case" == *"$filter"* ]]; then memory+=("$case"); fi
done
if (( ${#memory[@]} == 0 )); then exit 0; fi
if [[ ${FORMAT:-} == markdown ]]; then
  printf '\n| peak memory, whole process | ria MiB | PyTorch MiB | ratio |\n| --- | --- | --- | --- |\n'
  row='| %s | %.0f | %.0f | %.2f |\n'
else
  printf '%-56s %12s %12s %8s\n' "peak memory (whole process)" "ria MiB" "PyTorch MiB" ratio
  row='%-56s %12.0f %12.0f %8.2f\n'
fi
for case in "${memory[@]}"; do
  ria_kb=$( { RIA_THREADS=$threads /usr/bin/time -f '%M' \
    cargo bench --quiet --bench engine -- "$case" > /dev/null; } 2>&1 | tail -n 1)
  torch_kb=$( { RIA_THREADS=$threads /usr/bin/time -f '%M' "$python" tools/bench_pytorch.py "$case" > /dev/null; } 2>&1 | tail -n 1)
  awk -v c="$case" -v r="$ria_kb" -v t="$torch_kb" -v f="$row" 'BEGIN { printf f, c, r / 1024, t / 1024, r / t }'
done
