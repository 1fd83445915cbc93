/* kilo_env firmware: the kilolib program. Every control step (KE_TICKS_PER_STEP ticks of
 * kilo_ticks) it builds the observation of ke_contract.h from what it sensed during the
 * step, asks the controller for an action, applies the estimate update rule, drives the
 * motors, shows its state on the LED and updates the message it broadcasts.
 *
 * All state is in the one struct R; no dynamic memory. */
#include "kilolib.h"
#include "ke_contract.h"

#ifdef __AVR__
#include <avr/interrupt.h>
#define KE_CRITICAL_BEGIN uint8_t ke_sreg = SREG; cli()
#define KE_CRITICAL_END SREG = ke_sreg
#else
#define KE_CRITICAL_BEGIN do {} while (0)
#define KE_CRITICAL_END do {} while (0)
#endif

#define INIT_READINGS 64          /* light readings averaged before the first step */
#define SEED_HARD_BYTES 5         /* rand_hard() bytes in the generator's seed */
#define SEED_MARK 0xA5u           /* a fixed byte of the seed: it is never 0 */

typedef struct {
    ke_ctl_t ctl;
    ke_estimate_t est;
    ke_heard_t heard;             /* the messages of the last control step */
    ke_heard_t incoming;          /* filled by the receive interrupt */
    ke_inbox_t inbox;             /* what the estimate averages (receive interrupt) */
    int16_t obs[KE_OBS_DIM];
    ke_action_t last;
    uint32_t light_sum;
    uint16_t light_n;
    int16_t light;
    int16_t light_prev;
    uint16_t steps;
    uint32_t next_tick;
    uint8_t motion;               /* what the motors do now */
    uint64_t rng;                 /* xorshift64 state of the controller's draws, never 0 */
    message_t msg;
} robot_t;

static robot_t R;

#ifdef KE_TRACE
void ke_trace(const int16_t *obs, const uint16_t *u, const ke_action_t *a, uint16_t est_q,
              uint8_t inbox_n);
#endif

static void rx_message(message_t *m, distance_measurement_t *d) {
    if (m->type != NORMAL)
        return;
    uint16_t est = (uint16_t)(m->data[0] | ((uint16_t)m->data[1] << 8));
    uint16_t uid = (uint16_t)(m->data[3] | ((uint16_t)m->data[4] << 8));
    ke_heard_add(&R.incoming, uid, estimate_distance(d), est, m->data[2]);
    ke_inbox_add(&R.inbox, uid, est);     /* every message, as the env's inbox merges them */
}

static message_t *tx_message(void) {
    return &R.msg;
}

static void set_payload(uint16_t estimate_q, uint8_t signal) {
    KE_CRITICAL_BEGIN;
    R.msg.type = NORMAL;
    R.msg.data[0] = (uint8_t)(estimate_q & 0xFF);
    R.msg.data[1] = (uint8_t)(estimate_q >> 8);
    R.msg.data[2] = signal;
    R.msg.data[3] = (uint8_t)(kilo_uid & 0xFF);
    R.msg.data[4] = (uint8_t)(kilo_uid >> 8);
    for (uint8_t i = 5; i < 9; i++)
        R.msg.data[i] = 0;
    R.msg.crc = message_crc(&R.msg);
    KE_CRITICAL_END;
}

static void drive(uint8_t motion) {
    if (motion == R.motion)
        return;
    if (motion == KE_STOP) {
        set_motors(0, 0);
    } else {
        spinup_motors();          /* a motor switched on needs 15 ms at full power */
        if (motion == KE_FORWARD)
            set_motors(kilo_straight_left, kilo_straight_right);
        else if (motion == KE_LEFT)
            set_motors(kilo_turn_left, 0);
        else
            set_motors(0, kilo_turn_right);
    }
    R.motion = motion;
}

static uint8_t colour(const ke_action_t *a) {
#if KE_POLICY_PAPER
    (void)a;
    switch (R.ctl.phase) {        /* dispersing, waiting, sampling, consensus, phototaxis */
    case 0: return RGB(1, 0, 0);
    case 1: return RGB(0, 0, 1);
    case 2: return RGB(1, 1, 0);
    case 3: return RGB(0, 1, 1);
    default: return RGB(0, 1, 0);
    }
#else
    switch (a->signal) {
    case 0: return RGB(1, 0, 0);
    case 1: return RGB(0, 0, 1);
    case 2: return RGB(0, 1, 0);
    case 3: return RGB(1, 0, 1);
    default: return RGB(1, 1, 1);
    }
#endif
}

/* The controller's uniforms. kilolib's rand_seed() takes one byte and rand_soft() keeps an
 * 8-bit state (plus a counter that starts at 0), so seeding it at boot gives one of 256
 * streams: in a swarm of 40, ~2.6 robots share one. Instead: Marsaglia's xorshift64
 * (period 2^64 - 1), seeded once from SEED_HARD_BYTES rand_hard() bytes, SEED_MARK and
 * kilo_uid packed into 64 bits, scrambled by splitmix64's finaliser (a bijection that maps
 * 0 to 0 only). Distinct (bytes, uid) give distinct states, robots of distinct uids never
 * share a state, and the mark keeps it nonzero. docs/FIRMWARE.md has the numbers. */
static uint64_t seed_state(const uint8_t *hard, uint16_t uid) {
    uint64_t z = ((uint64_t)SEED_MARK << 16) | uid;
    for (uint8_t k = 0; k < SEED_HARD_BYTES; k++)
        z |= (uint64_t)hard[k] << (24 + 8 * k);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static uint16_t draw16(void) {    /* the top 16 bits of the next xorshift64 state */
    uint64_t x = R.rng;
    x ^= x << 13;
    x ^= x >> 7;
    x ^= x << 17;
    R.rng = x;
    return (uint16_t)(x >> 48);
}

static void control_step(void) {
    int16_t light = R.light;
    if (R.light_n)
        light = (int16_t)((R.light_sum + R.light_n / 2) / R.light_n);
    R.light_sum = 0;
    R.light_n = 0;
    R.light_prev = R.light;
    R.light = light;
    uint8_t inbox_n;
    int32_t inbox_sum;
    KE_CRITICAL_BEGIN;
    R.heard = R.incoming;
    R.incoming.n = 0;
    ke_inbox_take(&R.inbox, &inbox_n, &inbox_sum);  /* the update window up to now */
    KE_CRITICAL_END;
    ke_heard_sort(&R.heard);
    ke_build_obs(R.obs, R.light, R.light_prev, ke_estimate_q(&R.est), R.steps, &R.last,
                 &R.heard);
    uint16_t u[KE_DRAWS];
    for (uint8_t k = 0; k < KE_DRAWS; k++)
        u[k] = draw16();
    ke_action_t a;
    ke_ctl_act(&R.ctl, R.obs, u, &a);
#ifdef KE_TRACE
    ke_trace(R.obs, u, &a, ke_estimate_q(&R.est), inbox_n);
#endif
    ke_estimate_update(&R.est, a.update, R.light, inbox_n, inbox_sum);
    if (a.update != KE_HOLD) {    /* every rule but HOLD ends the update window */
        KE_CRITICAL_BEGIN;
        ke_inbox_drop_taken(&R.inbox);
        KE_CRITICAL_END;
    }
    drive(a.motion);
    set_color(colour(&a));
    set_payload(ke_estimate_q(&R.est), a.signal);
    R.last = a;
    if (R.steps < 0xFFFFu)
        R.steps++;
}

static void setup(void) {
    uint8_t hard[SEED_HARD_BYTES];
    for (uint8_t k = 0; k < SEED_HARD_BYTES; k++)
        hard[k] = rand_hard();
    R.rng = seed_state(hard, kilo_uid);
    ke_ctl_reset(&R.ctl);
    R.incoming.n = 0;
    R.heard.n = 0;
    R.last.motion = KE_STOP;
    R.last.update = KE_HOLD;
    R.last.signal = 0;
    R.motion = KE_STOP;
    R.steps = 0;
    uint32_t sum = 0;
    uint8_t n = 0;
    while (n < INIT_READINGS) {   /* the first sample, as the env's reset reading */
        int16_t v = get_ambientlight();
        if (v >= 0) {
            sum += (uint16_t)v;
            n++;
        }
    }
    R.light = (int16_t)((sum + INIT_READINGS / 2) / INIT_READINGS);
    R.light_prev = R.light;
    ke_estimate_init(&R.est, R.light);
    set_payload(ke_estimate_q(&R.est), 0);
    set_color(RGB(0, 0, 0));
    R.next_tick = kilo_ticks + KE_TICKS_PER_STEP;
}

static void loop(void) {
    int16_t v = get_ambientlight();   /* -1 while a message is being received */
    if (v >= 0 && R.light_n < 0xFFFFu) {
        R.light_sum += (uint16_t)v;
        R.light_n++;
    }
    if ((int32_t)(kilo_ticks - R.next_tick) >= 0) {
        R.next_tick += KE_TICKS_PER_STEP;
        /* never catch up in a burst (after a pause, or before the overhead controller's
         * RUN, when kilolib does not call loop): the next step is a full step away */
        if ((int32_t)(kilo_ticks - R.next_tick) >= 0)
            R.next_tick = kilo_ticks + KE_TICKS_PER_STEP;
        control_step();
    }
}

int main(void) {
    kilo_init();
    kilo_message_rx = rx_message;
    kilo_message_tx = tx_message;
    kilo_start(setup, loop);
    return 0;
}
