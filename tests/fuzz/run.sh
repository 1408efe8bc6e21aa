#!/usr/bin/env bash
# Runs fuzz targets one after another, each from the committed seed corpus,
# for RUN_TIME seconds (default 600) on THREADS threads (default 1):
#   tests/fuzz/run.sh npz manifest          # these two
#   tests/fuzz/run.sh                       # every target
# A crash is also an input that runs over 1 s or over 2 GB. Prints each
# target's summary line; crashes stay in hfuzz_workspace/<target>/.
set -euo pipefail
cd "$(dirname "$0")"
export ORT_DYLIB_PATH=${ORT_DYLIB_PATH:-$PWD/../../deps/onnxruntime/libonnxruntime.so}
ALL="npz manifest detector_json state_fm state_ensemble score_fm score_ensemble"
for t in ${*:-$ALL}; do
  mkdir -p "hfuzz_workspace/$t/input"
  cp -n corpus/"$t"/* "hfuzz_workspace/$t/input/" 2>/dev/null || true
  HFUZZ_RUN_ARGS="-n ${THREADS:-1} --timeout 1 --rlimit_rss 2048 --run_time ${RUN_TIME:-600} -v" \
    cargo hfuzz run "$t" > "hfuzz_workspace/$t.log" 2>&1 || true
  echo "== $t: $(grep -a "Summary" -A3 "hfuzz_workspace/$t.log" | tr '\n' ' ' | cut -c1-400)"
  ls "hfuzz_workspace/$t"/*.fuzz 2>/dev/null | sed 's/^/   crash: /' || true
done
