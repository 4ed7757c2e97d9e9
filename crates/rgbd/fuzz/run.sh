#!/usr/bin/env bash
# Runs one fuzz target for a fixed time, niced, in one process, with the settings the
# runs in docs/fuzzing.md used. New corpus entries go to corpus/TARGET (ignored by git);
# the committed seeds in seeds/TARGET are read only. Crashes land in artifacts/TARGET.
#
#   ./run.sh TARGET [SECONDS]      e.g. ./run.sh poses 600
set -euo pipefail
target=$1
seconds=${2:-600}
cd "$(dirname "$0")"
mkdir -p "corpus/$target" "artifacts/$target" logs
RUSTC_BOOTSTRAP=1 nice -n 10 cargo fuzz run "$target" "corpus/$target" "seeds/$target" -- \
    -max_total_time="$seconds" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 \
    2>&1 | tee "logs/$target.log"
