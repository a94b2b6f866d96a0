/* lh_output.c - the frame being filled and the fixed output queue.  The frame is filled in
 * place in the queue's next free entry (no copy at close); only when the queue was full
 * as the frame began does it go to the spare `cur`, copied in at close if room was made
 * meanwhile, else dropped (frame_overflow). */
#include <string.h>

#include "lh_internal.h"

void lh_output_close(lh_decoder_t *d)
{
    if (d->cur_any) {
        lh_frame_t *f = lh_output_frame(d);
        f->cycle = d->stats.frames_out + d->stats.frame_overflow;
        if (d->cur_slot < LH_FRAME_QUEUE) {
            /* the queue's tail: pops since the frame began moved only its head */
            d->q_count++;
            d->stats.frames_out++;
        } else if (d->q_count < LH_FRAME_QUEUE) {
            d->q[(d->q_head + d->q_count) % LH_FRAME_QUEUE] = d->cur;
            d->q_count++;
            d->stats.frames_out++;
        } else {
            d->stats.frame_overflow++;
        }
    }
    d->cur_slot = (uint8_t)(d->q_count < LH_FRAME_QUEUE ? (d->q_head + d->q_count) % LH_FRAME_QUEUE
                                                        : LH_FRAME_QUEUE);
    memset(lh_output_frame(d), 0, sizeof(lh_frame_t));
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
