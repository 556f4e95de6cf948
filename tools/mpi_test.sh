#!/usr/bin/env bash
# Data-parallel training under MPI, end to end (docs/scaling.md). Installs MPICH if it is
# missing, builds the MPI binary (`cargo build --release -p ria-mpi`: mpi/, which reuses
# the compiled ria library), and checks:
#   1. `mpirun -n 2 ria-mpi train` trains the weights `ria train --simulate-ranks 2` trains, bit for bit;
#   2. a second job on a running job's folder is refused by its lock; a rank killed with
#      SIGKILL stops the job with a message naming it, and `--resume`
#      then ends with the uninterrupted run's weights, bit for bit;
#   3. refused setups: more ranks than frames in a batch; a ria built without MPI under mpirun.
# MPICH runs as root without further settings (Open MPI would need
# OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1).
#   tools/mpi_test.sh
#   tools/mpi_test.sh --install-only   MPICH and libclang only (.ci/run, beside the suite)
set -euo pipefail
cd "$(dirname "$0")/.."
install_only=0
case "${1:-}" in
  "") ;;
  --install-only) install_only=1 ;;
  *) echo "mpi_test: unknown argument $1 (--install-only)" >&2; exit 2 ;;
esac
need=0
command -v mpirun >/dev/null 2>&1 || need=1
command -v mpicc >/dev/null 2>&1 || need=1
ls /usr/lib/llvm-*/lib/libclang*.so* >/dev/null 2>&1 || need=1
if (( need )); then
  echo "installing MPICH and libclang (bindgen needs it)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mpich libmpich-dev libclang-dev >/dev/null
fi
(( install_only )) && exit 0
# In the default target directory, so that the ria library and the dependencies the
# test build compiled are reused: only the MPI crates and mpi/ compile.
echo "building ria-mpi (cargo build --release -p ria-mpi)"
cargo build --release --quiet -p ria-mpi
cargo build --release --quiet
mpi_ria=$PWD/target/release/ria-mpi
plain_ria=$PWD/target/release/ria
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

"$plain_ria" generate --out "$work/data" --count 200 --size 128x224 --seed 3 > /dev/null
common=(--data "$work/data" --arch mobilenet_v2 --width 0.35 --depth 2 --size 128x224 --hidden 32 --embed 16
        --gate --epochs 3 --max-train 96 --max-val 12 --lr 0.05 --attention-supervision 1
        --sync-batchnorm --checkpoint-every 1 --seed 5)

echo "1. mpirun -n 2 against 2 simulated ranks"
"$mpi_ria" train "${common[@]}" --batch-size 6 --out "$work/simulated" --simulate-ranks 2 > "$work/simulated.log" 2>&1 \
  || { cat "$work/simulated.log"; fail "the simulated run"; }
mpirun -n 2 "$mpi_ria" train "${common[@]}" --batch-size 6 --out "$work/mpi" > "$work/mpi.log" 2>&1 \
  || { cat "$work/mpi.log"; fail "the MPI run"; }
grep -q "data-parallel: MPI, 2 processes" "$work/mpi.log" || { cat "$work/mpi.log"; fail "the MPI run did not say it ran on 2 MPI ranks"; }
cmp "$work/simulated/model.safetensors" "$work/mpi/model.safetensors" \
  || fail "mpirun -n 2 and --simulate-ranks 2 trained different weights"
echo "   the same weights, bit for bit ($(stat -c %s "$work/mpi/model.safetensors") bytes)"
grep -q '"communication_seconds"' "$work/mpi/metrics.jsonl" || fail "metrics.jsonl has no per-rank timings"
"$plain_ria" eval --weights "$work/mpi/model.safetensors" --data "$work/data" --batch-size 7 --json "$work/eval1.json" > /dev/null
mpirun -n 2 "$mpi_ria" eval --weights "$work/mpi/model.safetensors" --data "$work/data" --batch-size 7 --json "$work/eval2.json" > "$work/eval2.log" 2>&1 \
  || { cat "$work/eval2.log"; fail "the MPI eval"; }
cmp "$work/eval1.json" "$work/eval2.json" || fail "mpirun -n 2 ria eval reported other figures than one process"
echo "   ria eval under mpirun -n 2: the one-process report, byte for byte"

echo "2. SIGKILL of rank 1, then --resume"
mpirun -n 2 "$mpi_ria" train "${common[@]}" --batch-size 6 --out "$work/killed" > "$work/killed.log" 2>&1 &
job=$!
for _ in $(seq 1 600); do [[ -e "$work/killed/state.safetensors" ]] && break; sleep 0.05; done
[[ -e "$work/killed/state.safetensors" ]] || fail "no checkpoint appeared"
# One writer per run folder: a second job on the running job's folder is refused.
if mpirun -n 2 "$mpi_ria" train --resume "$work/killed" > "$work/second.log" 2>&1; then
  fail "a second mpirun job wrote the folder of a running one"
fi
grep -q "is in use by ria (pid" "$work/second.log" || { cat "$work/second.log"; fail "the second job was not refused by the lock"; }
echo "   a second job on its folder while it runs: refused ($(grep -o 'in use by ria (pid [0-9]* on host [^)]*)' "$work/second.log" | head -n 1))"
kill -0 "$job" 2>/dev/null || fail "the run ended before the kill (the second job took too long)"
rank1=""
for pid in $(pgrep -f "$work/killed" || true); do
  if tr '\0' '\n' < "/proc/$pid/environ" 2>/dev/null | grep -qx "PMI_RANK=1"; then rank1=$pid; fi
done
[[ -n "$rank1" ]] || fail "rank 1's process not found"
kill -0 "$job" 2>/dev/null || fail "the run ended before the kill"
kill -9 "$rank1"
if wait "$job"; then fail "the job went on after rank 1 was killed"; fi
# MPICH names the process that died by its PID; ria's start-up line says which rank it was.
grep -q "PID $rank1 RUNNING AT" "$work/killed.log" || { cat "$work/killed.log"; fail "mpirun did not report the killed process"; }
grep -q "rank 1 pid $rank1 on" "$work/killed.log" || { cat "$work/killed.log"; fail "the log does not say which rank PID $rank1 was"; }
echo "   stopped: mpirun reports PID $rank1, which the log names: $(grep -o "rank 1 pid $rank1 on [^,)]*" "$work/killed.log")"
mpirun -n 2 "$mpi_ria" train --resume "$work/killed" > "$work/resumed.log" 2>&1 \
  || { cat "$work/resumed.log"; fail "the resumed run"; }
echo "   $(grep -m1 resuming "$work/resumed.log")"
cmp "$work/killed/model.safetensors" "$work/mpi/model.safetensors" \
  || fail "the resumed run's weights differ from the uninterrupted run's"
echo "   resumed to the uninterrupted run's weights, bit for bit"

echo "3. refused setups"
if mpirun -n 3 "$mpi_ria" train "${common[@]}" --batch-size 2 --out "$work/bad" > "$work/bad.log" 2>&1; then
  fail "3 ranks for batches of 2 were accepted"
fi
grep -q "3 ranks for a global batch of 2" "$work/bad.log" || { cat "$work/bad.log"; fail "no clear message for 3 ranks, batch 2"; }
[[ ! -e "$work/bad" ]] || fail "a refused run wrote its folder"
if mpirun -n 2 "$plain_ria" train "${common[@]}" --batch-size 6 --out "$work/plain" > "$work/plain.log" 2>&1; then
  fail "a ria without MPI ran under mpirun"
fi
grep -q "built without MPI" "$work/plain.log" || { cat "$work/plain.log"; fail "no clear message for a ria without MPI"; }
echo "   both refused with their reasons"
echo "mpi_test: all passed"
