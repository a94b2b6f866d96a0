/*
 * lh_diff.h - the oracle of the decoder's fast paths (lh_reorder.c): the default build of
 * the core against its reference build (LH_REFERENCE_PATH=1: every pulse on the general
 * path), fed the same pulses and popped on the same schedule.  Every frame popped (all of
 * lh_frame_t, bytes), the whole lh_stats_t and the locked flag after every pulse, and the
 * OOTX state of every station at the end must be identical.
 *
 * The reference build's symbols carry the prefix lhref_ (objcopy --redefine-syms,
 * cmake/lh_reference_core.cmake), so both builds link into one program; the decoder state
 * is the same struct in both.  Used by fuzz/fuzz_diff.c and tests/host/diff_replay.c.
 */
#ifndef LH_DIFF_H
#define LH_DIFF_H

#include <stddef.h>
#include <stdint.h>

#include "lh_decoder.h"

/* When frames are popped: after every pulse, every 37th pulse, only at the end (queue
 * overflow and the spare frame), every 5th pulse. */
enum { LH_POP_EVERY = 0, LH_POP_37 = 1, LH_POP_END = 2, LH_POP_5 = 3, LH_POP_SCHEDULES = 4 };

/* Both builds over p[0..n) with cfg, then flush.  0: identical; else the first
 * difference is printed to stderr (with `what`) and 1 returned. */
int lh_diff_run(const lh_config_t *cfg, const lh_pulse_t *p, size_t n, unsigned sched,
                const char *what);

/* A fuzz input (fuzz/lh_fuzz_input.h); sched < 0: the schedule from its byte 3. */
int lh_diff_fuzz_input(const uint8_t *data, size_t size, int sched, const char *what);

/* A recorded stream (32-bit counter, cfg as recorded) in the variants the fast paths
 * branch on: as recorded, 24-bit counter (unwrapping: the general path), centre floor,
 * one station; each with the pop schedules every / 37th / end.  Returns the number of
 * variants that differed. */
int lh_diff_variants(const lh_pulse_t *p, size_t n, const lh_config_t *cfg, const char *name);

#endif /* LH_DIFF_H */
