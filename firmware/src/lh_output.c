/* lh_output.c - the frame being filled and the fixed output queue. */
#include <string.h>

#include "lh_internal.h"

void lh_output_close(lh_decoder_t *d)
{
    if (d->cur_any) {
        d->cur.cycle = d->stats.frames_out + d->stats.frame_overflow;
        if (d->q_count >= LH_FRAME_QUEUE) {
            d->stats.frame_overflow++;
        } else {
            unsigned tail = (d->q_head + d->q_count) % LH_FRAME_QUEUE;
            d->q[tail] = d->cur;
            d->q_count++;
            d->stats.frames_out++;
        }
    }
    memset(&d->cur, 0, sizeof d->cur);
    d->cur_keys = 0;
    d->cur_any = false;
}

bool lh_decoder_pop(lh_decoder_t *d, lh_frame_t *out)
{
    if (d->q_count == 0u)
        return false;
    *out = d->q[d->q_head];
    d->q_head = (uint8_t)((d->q_head + 1u) % LH_FRAME_QUEUE);
    d->q_count--;
    return true;
}
