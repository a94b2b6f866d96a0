/*
 * lh_test.h - the smallest test harness that runs the same on the host and on a Cortex-M4
 * under qemu with semihosting: printf and a return code, no fork, no files.
 */
#ifndef LH_TEST_H
#define LH_TEST_H

#include <stdio.h>

extern int lh_test_failures;
extern int lh_test_checks;

#define LH_CHECK(cond)                                                                    \
    do {                                                                                  \
        lh_test_checks++;                                                                 \
        if (!(cond)) {                                                                    \
            lh_test_failures++;                                                           \
            printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond);                        \
        }                                                                                 \
    } while (0)

#define LH_CHECK_EQ(a, b)                                                                 \
    do {                                                                                  \
        long long lh_a_ = (long long)(a), lh_b_ = (long long)(b);                         \
        lh_test_checks++;                                                                 \
        if (lh_a_ != lh_b_) {                                                             \
            lh_test_failures++;                                                           \
            printf("FAIL %s:%d: %s == %s (%lld != %lld)\n", __FILE__, __LINE__, #a, #b,    \
                   lh_a_, lh_b_);                                                         \
        }                                                                                 \
    } while (0)

/* Call first in main: opens the semihosting console on the target, nothing on the host. */
void lh_test_begin(const char *name);
/* Prints the summary; returns main's exit code (0 = all passed). */
int lh_test_end(const char *name);

#endif /* LH_TEST_H */
