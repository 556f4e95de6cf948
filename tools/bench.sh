#!/usr/bin/env bash
# Runs ria's benchmarks and PyTorch's on the same machine with the same thread count,
# and prints one table: case, ria median, PyTorch median, ratio ria/PyTorch.
#   PYTHON=/tmp/peer/bin/python RIA_THREADS=2 tools/bench.sh [FILTER]
set -euo pipefail
cd "$(dirname "$0")/.."
threads=${RIA_THREADS:-2}
python=${PYTHON:-/tmp/peer/bin/python}
out=$(mktemp -d)
RIA_THREADS=$threads RAYON_NUM_THREADS=$threads cargo bench --quiet --bench engine -- ${1:-} > "$out/ria.tsv"
RIA_THREADS=$threads "$python" tools/bench_pytorch.py ${1:-} > "$out/torch.tsv"
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores, $threads threads"
printf '%-52s %12s %12s %8s\n' case "ria ms" "PyTorch ms" ratio
join -t $'\t' <(sort "$out/ria.tsv") <(sort "$out/torch.tsv") | sort -t $'\t' -k1,1 | \
  awk -F'\t' '{ printf "%-52s %12.2f %12.2f %8.2f\n", $1, $2, $3, $2 / $3 }'
