/* lh_test.c - harness for lh_test.h; on the target also the semihosting exit and a fault
 * handler that reports the vector and fails the test instead of hanging qemu. */
#include "lh_test.h"

#include <stdlib.h>

int lh_test_failures;
int lh_test_checks;

#if defined(__arm__)
extern void initialise_monitor_handles(void);

/* exit() runs newlib's __libc_fini_array, which calls _fini; with -nostartfiles (our own
 * reset handler) there is no crti.o to provide _init/_fini, and there is nothing to run. */
void _init(void);
void _fini(void);
void _init(void) {}
void _fini(void) {}

void lh_pre_main(void);
void lh_pre_main(void) { initialise_monitor_handles(); }

void lh_after_main(int rc)
{
    fflush(stdout);
    exit(rc);
}

void lh_fault(unsigned vector)
{
    printf("FAULT: exception %u\n", vector);
    fflush(stdout);
    exit(100 + (int)vector);
}
#endif

void lh_test_begin(const char *name)
{
    printf("== %s\n", name); /* on the target the console was opened by lh_pre_main */
}

int lh_test_end(const char *name)
{
    printf("%s: %d checks, %d failures\n", name, lh_test_checks, lh_test_failures);
    return lh_test_failures == 0 ? 0 : 1;
}
