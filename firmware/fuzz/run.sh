#!/bin/sh
# Build the libFuzzer targets and run each for a while.
#   firmware/fuzz/run.sh [seconds-per-target (default 30)] [extra libFuzzer flags...]
# e.g. the CI run: firmware/fuzz/run.sh 30 ; a long run: firmware/fuzz/run.sh 3000 -runs=10000000
# fuzz_diff is the fast-path oracle (fuzz_diff.c); its findings go to regressions/decoder_*.
set -eu
HERE=$(cd "$(dirname "$0")" && pwd)
BUILD=${LH_FUZZ_BUILD:-$HERE/../build/fuzz}
SECS=${1:-30}
[ $# -gt 0 ] && shift
cmake -S "$HERE" -B "$BUILD" -G Ninja -DCMAKE_C_COMPILER=clang -DCMAKE_BUILD_TYPE=RelWithDebInfo >/dev/null
cmake --build "$BUILD"
# LH_FUZZ_TARGETS picks targets, e.g. LH_FUZZ_TARGETS=diff run.sh 300 (default: all three)
for t in ${LH_FUZZ_TARGETS:-decoder reader diff}; do
    seeds=$t
    [ "$t" = diff ] && seeds=decoder   # the oracle reads the decoder's inputs
    mkdir -p "$BUILD/corpus_$t" "$BUILD/artifacts_$t"
    echo "== fuzz_$t: ${SECS} s"
    "$BUILD/fuzz_$t" -max_total_time="$SECS" -print_final_stats=1 \
        -artifact_prefix="$BUILD/artifacts_$t/" "$@" \
        "$BUILD/corpus_$t" "$HERE/corpus/$seeds"
done
