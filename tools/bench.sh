#!/usr/bin/env bash
# Runs ria's benchmarks and PyTorch's on the same machine with the same thread count,
# case by case, and prints one table: case, ria median, PyTorch median, ratio
# ria/PyTorch (medians over ROUNDS rounds, default 3, with the range of the ratio); then the
# peak memory of each training step, measured in a process of its own for each side
# (the whole process's peak resident set: model, inputs, activations, gradients).
#   PYTHON=/tmp/peer/bin/python RIA_THREADS=2 [ROUNDS=3] tools/bench.sh [FILTER]
set -euo pipefail
cd "$(dirname "$0")/.."
threads=${RIA_THREADS:-2}
python=${PYTHON:-/tmp/peer/bin/python}
filter=${1:-}
rounds=${ROUNDS:-3}
out=$(mktemp -d)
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
ria() { RIA_THREADS=$threads RAYON_NUM_THREADS=$threads cargo bench --quiet --bench engine -- "$1" \
  | awk -F'\t' -v c="$1" '$1 == c' >> "$out/ria.$2.tsv"; }
torch() { RIA_THREADS=$threads "$python" tools/bench_pytorch.py "$1" \
  | awk -F'\t' -v c="$1" '$1 == c' >> "$out/torch.$2.tsv"; }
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
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores, $threads threads, $rounds rounds"
python3 tools/bench_table.py "$out"
printf '%-56s %12s %12s %8s\n' "peak memory (whole process)" "ria MiB" "PyTorch MiB" ratio
for arch in mobilenet_v2 resnet50; do
  case="$arch train step b10 180x320 T34"
  if [[ -n "$filter" && "$case" != *"$filter"* ]]; then continue; fi
  ria_kb=$( { RIA_THREADS=$threads RAYON_NUM_THREADS=$threads /usr/bin/time -f '%M' \
    cargo bench --quiet --bench engine -- "$case" > /dev/null; } 2>&1 | tail -n 1)
  torch_kb=$( { RIA_THREADS=$threads /usr/bin/time -f '%M' "$python" tools/bench_pytorch.py "$case" > /dev/null; } 2>&1 | tail -n 1)
  awk -v c="$case" -v r="$ria_kb" -v t="$torch_kb" 'BEGIN { printf "%-56s %12.0f %12.0f %8.2f\n", c, r / 1024, t / 1024, r / t }'
done
