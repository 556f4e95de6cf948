#!/usr/bin/env bash
# Runs one fuzz target for a while on the committed corpus, then minimizes the corpus
# and packs it again (fuzz/corpus/TARGET.tar.gz). Needs a nightly toolchain and
# cargo-fuzz (`cargo install cargo-fuzz`); ria itself never does.
#   tools/fuzz.sh TARGET [SECONDS, default 600]
# TARGET: checkpoint, dataset_json, image, train_config, reason_mask, eval_json, scenes,
# run_folder (fuzz/fuzz_targets/; each file's header says what it checks).
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
target=${1:?usage: tools/fuzz.sh TARGET [SECONDS]}
seconds=${2:-600}
case $target in
  checkpoint) max_len=45000 ;;
  dataset_json) max_len=45000 ;;
  image) max_len=8192 ;;
  train_config) max_len=4096 ;;
  reason_mask) max_len=8192 ;;
  eval_json) max_len=16384 ;;
  scenes) max_len=16384 ;;
  run_folder) max_len=65536 ;;
  *) echo "unknown target $target" >&2; exit 2 ;;
esac
work=$(mktemp -d)
mkdir -p "$work/$target"
if [[ -f corpus/$target.tar.gz ]]; then tar xzf "corpus/$target.tar.gz" -C "$work"; fi
cp seeds/$target/* "$work/$target/"
# -s none: no sanitizer (safe Rust); libFuzzer still stops on a panic, an abort, a
# time-out or more than 2 GiB of memory.
cargo +nightly fuzz run -s none "$target" "$work/$target" -- \
  -max_total_time="$seconds" -max_len="$max_len" -rss_limit_mb=2048 -print_final_stats=1
cargo +nightly fuzz cmin -s none "$target" "$work/$target" -- -max_len="$max_len"
mkdir -p corpus
tar czf "corpus/$target.tar.gz" -C "$work" "$target"
echo "corpus/$target.tar.gz: $(ls "$work/$target" | wc -l) inputs"
