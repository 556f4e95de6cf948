#!/usr/bin/env bash
# Mutation testing (cargo-mutants) of the code whose bugs would be silent wrong results:
# src/eval, src/audit, src/data/reasons.rs and src/train/state.rs. Not part of CI: its
# time and the last measured kill rates are in docs/reliability.md.
#   tools/mutants.sh [AREA...]    AREA: reasons, state, eval, audit (default: all four)
#   tools/mutants.sh --summary [AREA...]    only the table of the last run's results
# Each area runs in two passes, on a copy of the tree (the working tree is never touched):
#   1. every mutant against the library's unit tests: a mutant costs one rebuild of the
#      library's test binary (which holds tests/it too: 263 s against 150 s of compile
#      on the 2-core AVX2 EPYC) and a two-second test run;
#   2. the mutants that survived, against the integration tests named for the area below
#      (--iterate skips the mutants pass 1 caught). tests/it is compiled into the
#      library's test binary (tests/it/main.rs), so pass 1 skips its modules (`integration::`)
#      and pass 2 runs them with `--tests`, which also builds the mutated `ria` binary
#      they run (`--lib` alone would leave the old one, which common.rs refuses).
# Results: target/mutants-out/AREA/mutants.out/ (missed.txt lists the survivors;
# previously_caught.txt and caught.txt the killed). A summary is printed at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! cargo mutants --version >/dev/null 2>&1; then
  cargo install --locked cargo-mutants@27.1.0
fi
# One build folder kept between runs: the dependencies build once (the `mutants` profile
# in Cargo.toml), and each pass rebuilds only ria.
export CARGO_TARGET_DIR=$PWD/target/mutants-lab
# One run at a time: two cargo-mutants sharing the folder overwrite each other's test
# binary between its build and its run, and each then tests the other's mutant (seen:
# a mutant "missed" whose test fails when applied by hand).
out=$PWD/target/mutants-out
summary_only=false
if [[ ${1:-} == --summary ]]; then summary_only=true; shift; fi
areas=("$@")
[[ ${#areas[@]} -gt 0 ]] || areas=(reasons state eval audit)
if ! $summary_only; then
  mkdir -p "$CARGO_TARGET_DIR"
  exec 9>"$CARGO_TARGET_DIR/.mutants.lock"
  if ! flock -n 9; then
    echo "tools/mutants.sh: another run holds $CARGO_TARGET_DIR; wait for it to end" >&2
    exit 1
  fi
fi

# cargo-mutants exits 2 when a mutant survives and 3 on a time-out: both are results.
mutants() { cargo mutants "$@" || { rc=$?; [[ $rc -eq 2 || $rc -eq 3 ]] || exit $rc; }; }

for area in "${areas[@]}"; do
  $summary_only && break
  case $area in
    reasons) files=(-f src/data/reasons.rs); it=(data:: pipeline::generate) ;;
    state) files=(-f src/train/state.rs); it=(reliability:: faults:: pipeline::generate) ;;
    eval) files=(-f 'src/eval/**'); it=(pipeline:: cli::baselines mistakes::) ;;
    audit) files=(-f 'src/audit/**'); it=(pipeline::audit attribution:: mistakes::) ;;
    *) echo "unknown area $area (reasons, state, eval, audit)" >&2; exit 2 ;;
  esac
  start=$(date +%s)
  mutants "${files[@]}" -o "$out/$area" --cargo-arg=--lib -- -- --skip integration::
  if [[ -s $out/$area/mutants.out/missed.txt ]]; then
    mutants "${files[@]}" -o "$out/$area" --iterate --cargo-arg=--tests -- -- "${it[@]/#/integration::}"
  fi
  echo "$area: $(( ($(date +%s) - start) / 60 )) min" >> "$out/times.txt"
done

echo
printf '%-8s %7s %7s %7s %9s %10s\n' area killed missed timeout unviable "kill rate"
for area in "${areas[@]}"; do
  d=$out/$area/mutants.out
  count() { cat "$@" 2>/dev/null | grep -c . || true; }
  killed=$(count "$d/caught.txt" "$d/previously_caught.txt")
  missed=$(count "$d/missed.txt")
  timeout=$(count "$d/timeout.txt")
  unviable=$(count "$d/unviable.txt")
  total=$((killed + missed + timeout))
  rate=$(awk -v k="$((killed + timeout))" -v t="$total" 'BEGIN { printf "%.1f %%", t ? 100 * k / t : 0 }')
  printf '%-8s %7d %7d %7d %9d %10s\n' "$area" "$killed" "$missed" "$timeout" "$unviable" "$rate"
done
echo "(a time-out counts as killed: the mutant hung a test. Survivors: $out/AREA/mutants.out/missed.txt)"
