#!/usr/bin/env bash
# Runs ria's benchmarks and PyTorch's on the same machine with the same thread count,
# and prints one table: case, ria median, PyTorch median, ratio ria/PyTorch; then the
# peak memory of each training step, measured in a process of its own for each side
# (the whole process's peak resident set: model, inputs, activations, gradients).
#   PYTHON=/tmp/peer/bin/python RIA_THREADS=2 tools/bench.sh [FILTER]
set -euo pipefail
cd "$(dirname "$0")/.."
threads=${RIA_THREADS:-2}
python=${PYTHON:-/tmp/peer/bin/python}
filter=${1:-}
out=$(mktemp -d)
RIA_THREADS=$threads RAYON_NUM_THREADS=$threads cargo bench --quiet --bench engine -- "$filter" > "$out/ria.tsv"
RIA_THREADS=$threads "$python" tools/bench_pytorch.py "$filter" > "$out/torch.tsv"
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores, $threads threads"
printf '%-56s %12s %12s %8s\n' case "ria ms" "PyTorch ms" ratio
join -t $'\t' <(sort "$out/ria.tsv") <(sort "$out/torch.tsv") | sort -t $'\t' -k1,1 | \
  awk -F'\t' '{ printf "%-56s %12.2f %12.2f %8.2f\n", $1, $2, $3, $2 / $3 }'
printf '%-56s %12s %12s %8s\n' "peak memory (whole process)" "ria MiB" "PyTorch MiB" ratio
for arch in mobilenet_v2 resnet50; do
  case="$arch train step b10 180x320 T34"
  if [[ -n "$filter" && "$case" != *"$filter"* ]]; then continue; fi
  ria_kb=$( { RIA_THREADS=$threads RAYON_NUM_THREADS=$threads /usr/bin/time -f '%M' \
    cargo bench --quiet --bench engine -- "$case" > /dev/null; } 2>&1 | tail -n 1)
  torch_kb=$( { RIA_THREADS=$threads /usr/bin/time -f '%M' "$python" tools/bench_pytorch.py "$case" > /dev/null; } 2>&1 | tail -n 1)
  awk -v c="$case" -v r="$ria_kb" -v t="$torch_kb" 'BEGIN { printf "%-56s %12.0f %12.0f %8.2f\n", c, r / 1024, t / 1024, r / t }'
done
