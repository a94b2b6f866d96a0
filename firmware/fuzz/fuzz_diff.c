/*
 * fuzz_diff.c - libFuzzer target: the fast-path oracle.  Each input (lh_fuzz_input.h, the
 * corpus of fuzz_decoder) goes through the default core and its reference build
 * (LH_REFERENCE_PATH=1, every pulse on the general path); any difference in a frame, in a
 * stats counter or the lock flag after any pulse, or in the OOTX state aborts
 * (tests/host/lh_diff.c prints which).
 */
#include <stdint.h>
#include <stdlib.h>

#include "lh_diff.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (lh_diff_fuzz_input(data, size, -1, "fuzz input"))
        abort();
    return 0;
}
