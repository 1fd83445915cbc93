/* The robot's observation (ke_contract.h) from what kilolib gives it: its light readings,
 * the messages it heard in the last control step (distance from estimate_distance(), the
 * sender's estimate and signal from the payload), its own estimate, clock and last action.
 * The same vector as kilo_env.observation, in the integer units of ke_contract.h. */
#include "ke_contract.h"

void ke_heard_add(ke_heard_t *h, uint16_t uid, uint8_t dist_mm, uint16_t estimate_q,
                  uint8_t signal) {
    uint8_t i;
    for (i = 0; i < h->n; i++)
        if (h->nb[i].uid == uid)
            break;
    if (i == h->n) {
        if (h->n >= KE_NB_CAP)
            return;              /* table full: later senders are not counted */
        h->n++;
    }
    h->nb[i].uid = uid;
    h->nb[i].dist_mm = dist_mm;
    h->nb[i].estimate_q = estimate_q;
    h->nb[i].signal = signal;
}

void ke_heard_sort(ke_heard_t *h) {
    /* insertion sort: stable, at most KE_NB_CAP entries */
    for (uint8_t i = 1; i < h->n; i++) {
        ke_nb_t x = h->nb[i];
        uint8_t j = i;
        while (j > 0 && h->nb[j - 1].dist_mm > x.dist_mm) {
            h->nb[j] = h->nb[j - 1];
            j--;
        }
        h->nb[j] = x;
    }
}

void ke_build_obs(int16_t *obs, int16_t light, int16_t light_prev, uint16_t estimate_q,
                  uint16_t steps, const ke_action_t *last, const ke_heard_t *h) {
    for (uint8_t j = 0; j < KE_OBS_DIM; j++)
        obs[j] = 0;
    obs[KE_O_LIGHT] = light;
    obs[KE_O_LIGHT_CHANGE] = light - light_prev;
    obs[KE_O_ESTIMATE] = (int16_t)estimate_q;
    obs[KE_O_CLOCK] = (int16_t)(steps > KE_CLOCK_MAX ? KE_CLOCK_MAX : steps);
    obs[KE_O_HEARD] = h->n > KE_K ? KE_K : h->n;
    obs[KE_O_LAST_MOTION + last->motion] = 1;
    obs[KE_O_LAST_UPDATE + last->update] = 1;
    obs[KE_O_LAST_SIGNAL + last->signal] = 1;
    for (uint8_t k = 0; k < KE_K && k < h->n; k++) {
        int16_t *b = obs + KE_OWN_SIZE + k * KE_NB_SIZE;
        const ke_nb_t *nb = &h->nb[k];
        b[KE_NB_PRESENT] = 1;
        b[KE_NB_DISTANCE] = nb->dist_mm > KE_DIST_MAX_MM ? KE_DIST_MAX_MM : nb->dist_mm;
        b[KE_NB_ESTIMATE] = (int16_t)nb->estimate_q;
        if (nb->signal < KE_N_SIGNALS)
            b[KE_NB_SIGNAL + nb->signal] = 1;
    }
}
