#!/usr/bin/env bash
# Fuzzes every parser of outside bytes (fuzz/README.md): each target for RUNS executions
# (default 1000000), starting from its committed seeds, with libFuzzer's out-of-memory limit and
# a hang timeout. Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`).
#
#   tools/fuzz.sh [RUNS] [TARGET...]      e.g. tools/fuzz.sh 10000000 mavlink_rx
set -euo pipefail
cd "$(dirname "$0")/../fuzz"

runs=${1:-1000000}
shift || true
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(mavlink_rx scs_replies config replay dataset)

for target in "${targets[@]}"; do
  mkdir -p "corpus/$target"
  echo "== $target: $runs runs ($(date -u +%H:%M:%S))"
  started=$SECONDS
  # -timeout: an input taking 5 s is a hang; -rss_limit_mb: 2 GiB is an out-of-memory.
  cargo +nightly fuzz run "$target" "corpus/$target" "seeds/$target" -- \
    -runs="$runs" -timeout=5 -rss_limit_mb=2048 -print_final_stats=1 2>&1 |
    grep -E "^(#[0-9]+ +DONE|stat::number_of_executed_units|==[0-9]+==|SUMMARY|Done)|panicked|ERROR" || true
  status=${PIPESTATUS[0]}
  echo "$target: exit $status after $((SECONDS - started)) s"
  [ "$status" -eq 0 ] || exit "$status"
done
