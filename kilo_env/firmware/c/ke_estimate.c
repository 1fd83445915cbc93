/* The estimate update rules of kilo_env.estimates in fixed point: the estimate is held x 256,
 * the weights (alpha, neighbour memory, firmware neighbour weight) x 4096 (ke_config.h), so
 * every product fits in 31 bits. Neighbour estimates arrive x 32 (the payload) and are
 * averaged over the inbox (kilo_env.inbox), as in the env. */
#include "ke_contract.h"

#define W_ONE 4096L

void ke_estimate_init(ke_estimate_t *e, int16_t light) {
    e->z = (int32_t)light << 8;
    e->count = 1;
}

static int32_t mix(int32_t wz, int32_t z, int32_t wm, int32_t m, int32_t ws, int32_t s) {
    return (wz * z + wm * m + ws * s + W_ONE / 2) >> 12;
}

void ke_inbox_add(ke_inbox_t *b, uint16_t uid, uint16_t estimate_q) {
    uint8_t i;
    for (i = 0; i < b->n; i++)
        if (b->s[i].uid == uid)
            break;
    if (i == b->n) {
        if (b->n >= KE_NB_CAP)
            return;              /* full: a new sender waits for the next update window */
        b->n++;
        b->s[i].uid = uid;
    }
    b->s[i].estimate_q = estimate_q;
    b->s[i].fresh = 1;
}

void ke_inbox_take(ke_inbox_t *b, uint8_t *n, int32_t *sum) {
    int32_t total = 0;
    for (uint8_t i = 0; i < b->n; i++) {
        total += (int32_t)b->s[i].estimate_q << 3;
        b->s[i].fresh = 0;
    }
    *n = b->n;
    *sum = total;
}

void ke_inbox_drop_taken(ke_inbox_t *b) {
    /* messages that arrived after the take (while the controller ran) start the new window */
    uint8_t k = 0;
    for (uint8_t i = 0; i < b->n; i++)
        if (b->s[i].fresh)
            b->s[k++] = b->s[i];
    b->n = k;
}

void ke_estimate_update(ke_estimate_t *e, uint8_t rule, int16_t light, uint8_t n,
                        int32_t sum) {
    const int32_t s = (int32_t)light << 8;
    switch (rule) {
    case KE_SAMPLE_RESTART:
        e->z = s;
        e->count = 1;
        break;
    case KE_SAMPLE_MEAN:
        if (e->count < 0xFFFFu)
            e->count++;
        e->z += (s - e->z) / (int32_t)e->count;
        break;
    case KE_EQ1:
        e->z = mix(KE_W_ALPHA, e->z, W_ONE - KE_W_ALPHA, (s + sum) / (1 + n), 0, 0);
        break;
    case KE_NEIGHBOURS:
        if (n)
            e->z = mix(KE_W_MEMORY, e->z, W_ONE - KE_W_MEMORY, sum / n, 0, 0);
        break;
    case KE_FIRMWARE_MIX:
        if (n)
            e->z = mix(KE_W_MEMORY, e->z, KE_W_NEIGHBOUR, sum / n,
                       W_ONE - KE_W_MEMORY - KE_W_NEIGHBOUR, s);
        else
            e->z = mix(KE_W_MEMORY, e->z, 0, 0, W_ONE - KE_W_MEMORY, s);
        break;
    default:                                     /* KE_HOLD */
        break;
    }
    if (e->z < 0)
        e->z = 0;
    if (e->z > ((int32_t)KE_LIGHT_MAX << 8))
        e->z = (int32_t)KE_LIGHT_MAX << 8;
}

uint16_t ke_estimate_q(const ke_estimate_t *e) {
    return (uint16_t)((e->z + 4) >> 3);
}
