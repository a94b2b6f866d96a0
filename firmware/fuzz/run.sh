#!/bin/sh
# Build the libFuzzer targets and run each for a while.
#   firmware/fuzz/run.sh [seconds-per-target (default 30)] [extra libFuzzer flags...]
# e.g. the CI run: firmware/fuzz/run.sh 30 ; a long run: firmware/fuzz/run.sh 3000 -runs=10000000
set -eu
HERE=$(cd "$(dirname "$0")" && pwd)
BUILD=${LH_FUZZ_BUILD:-$HERE/../build/fuzz}
SECS=${1:-30}
[ $# -gt 0 ] && shift
cmake -S "$HERE" -B "$BUILD" -G Ninja -DCMAKE_C_COMPILER=clang -DCMAKE_BUILD_TYPE=RelWithDebInfo >/dev/null
cmake --build "$BUILD"
for t in decoder reader; do
    mkdir -p "$BUILD/corpus_$t" "$BUILD/artifacts_$t"
    echo "== fuzz_$t: ${SECS} s"
    "$BUILD/fuzz_$t" -max_total_time="$SECS" -print_final_stats=1 \
        -artifact_prefix="$BUILD/artifacts_$t/" "$@" \
        "$BUILD/corpus_$t" "$HERE/corpus/$t"
done
