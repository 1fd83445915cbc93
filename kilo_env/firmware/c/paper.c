/* The paper's controller (Raoufi, Romanczuk & Hamann, ICRA 2023) for one robot, in integers.
 *
 * The same state machine as kilo_env.baselines.paper.PaperController (dispersion, initial
 * samples, consensus iterations, consensus-based phototaxis), one robot at a time, reading
 * the integer observation of ke_contract.h. The replay test (tests/firmware) checks that it
 * takes the Python controller's action on every recorded robot-step.
 */
#include "ke_contract.h"

enum { PH_DISPERSING = 0, PH_WAITING = 1, PH_INIT_SAMPLES = 2, PH_CONSENSUS = 3,
       PH_PHOTOTAXIS = 4 };

static const uint8_t phase_signal[5] = { 0, 1, 2, 2, 2 };

void ke_ctl_reset(ke_ctl_t *c) {
    c->phase = PH_DISPERSING;
    c->walk_motion = KE_STOP;
    c->heard_acc = 0;
    c->dispersing_acc = 0;
    c->d_acc = KE_D_NONE;
    c->samples_taken = 0;
    c->iterations = 0;
    c->credit_ms = 0;
    c->t = 0;
    c->fresh = 1;
    c->turn_motion = KE_RIGHT;
    c->s_last = 0;
    c->e_last = 0;
    c->unchanged = 0;
    c->turn_left = 0;
    c->forward_left = 0;
}

/* Advance the iteration clock; 1 if the robot iterates this step. */
static uint8_t tick(ke_ctl_t *c) {
    c->credit_ms += KE_PAPER_DT_MS;
    if (c->credit_ms >= KE_PAPER_PERIOD_MS) {
        c->credit_ms -= KE_PAPER_PERIOD_MS;
        if (c->credit_ms > KE_PAPER_PERIOD_MS)
            c->credit_ms = KE_PAPER_PERIOD_MS;
        return 1;
    }
    return 0;
}

static uint8_t random_walk(uint16_t u) {
    if (u < 32768u)
        return KE_FORWARD;
    return u < 49152u ? KE_LEFT : KE_RIGHT;
}

static void begin_turn(ke_ctl_t *c, uint8_t motion, uint16_t forward_steps) {
    c->turn_left = KE_PAPER_TURN_STEPS - 1;
    c->turn_motion = motion;
    c->forward_left = forward_steps;
}

/* One CBPT step (kilo_env.baselines.motion.CBPT) with light s and estimate zq (x 32). */
static uint8_t cbpt_step(ke_ctl_t *c, int16_t s, int16_t zq, uint16_t u_turn) {
    int16_t e = (int16_t)(KE_ESTIMATE_SCALE * s - zq);
    if (e < 0)
        e = -e;
    if (c->fresh) {
        c->s_last = s;
        c->e_last = e;
        c->fresh = 0;
    }
    if (c->turn_left > 0) {
        c->turn_left--;
        return c->turn_motion;
    }
    if (c->forward_left > 0) {
        c->forward_left--;
        return KE_FORWARD;
    }
    if (e < KE_PAPER_STOP_BAND_Q)
        return KE_STOP;
    int16_t ds = s - c->s_last;
    if (ds < 0)
        ds = -ds;
    if (ds > KE_PAPER_CHANGE_T) {
        uint8_t motion;
        if (e < c->e_last) {
            motion = KE_FORWARD;
        } else {
            motion = KE_RIGHT;
            begin_turn(c, KE_RIGHT, KE_PAPER_FORWARD_STEPS);
        }
        c->s_last = s;
        c->e_last = e;
        c->unchanged = 0;
        return motion;
    }
    if (c->unchanged >= KE_PAPER_LOST_STEPS) {
        uint8_t side = (uint32_t)u_turn < KE_PAPER_P_RIGHT_U16 ? KE_RIGHT : KE_LEFT;
        begin_turn(c, side, 0);
        c->unchanged = 0;
        return side;
    }
    c->unchanged++;
    return KE_FORWARD;
}

static int8_t signal_of(const int16_t *hot) {
    for (uint8_t q = 0; q < KE_N_SIGNALS; q++)
        if (hot[q])
            return (int8_t)q;
    return -1;
}

void ke_ctl_act(ke_ctl_t *c, const int16_t *o, const uint16_t *u, ke_action_t *a) {
    const int16_t s = o[KE_O_LIGHT];
    const int16_t zq = o[KE_O_ESTIMATE];

    /* ---- this step's neighbour table */
    uint8_t count = 0, nb_dispersing = 0, nb_not_sharing = 0;
    uint16_t d = KE_D_NONE;
    for (uint8_t k = 0; k < KE_K; k++) {
        const int16_t *b = o + KE_OWN_SIZE + k * KE_NB_SIZE;
        if (!b[KE_NB_PRESENT])
            continue;
        count++;
        int8_t sig = signal_of(b + KE_NB_SIGNAL);
        if (sig == 0)
            nb_dispersing = 1;
        if (sig != 2)
            nb_not_sharing = 1;
        if ((uint16_t)b[KE_NB_DISTANCE] < d)
            d = (uint16_t)b[KE_NB_DISTANCE];
    }
#if KE_PAPER_DISTANCE_LAST
    if (count) {    /* one uniformly chosen heard neighbour: the pick-th present slot */
        uint8_t pick = (uint8_t)(((uint32_t)u[2] * count) >> 16), seen = 0;
        for (uint8_t k = 0; k < KE_K; k++) {
            const int16_t *b = o + KE_OWN_SIZE + k * KE_NB_SIZE;
            if (b[KE_NB_PRESENT] && seen++ == pick) {
                d = (uint16_t)b[KE_NB_DISTANCE];
                break;
            }
        }
    }
#endif

    /* ---- what was heard since the last dispersion decision */
    if (count) {
        c->heard_acc = 1;
#if KE_PAPER_DISTANCE_LAST
        c->d_acc = d;
#else
        if (d < c->d_acc)
            c->d_acc = d;
#endif
    }
    if (nb_dispersing)
        c->dispersing_acc = 1;
    const uint8_t decide = (c->t % KE_PAPER_WALK_STEPS) == 0;
    c->t++;
    const uint8_t heard = c->heard_acc && decide;
    const uint8_t close = heard && c->d_acc < KE_PAPER_THRESHOLD_MM;
    const uint8_t far = heard && !close;
    const uint8_t dispersing_heard = c->dispersing_acc;
    if (decide) {
        c->heard_acc = 0;
        c->d_acc = KE_D_NONE;
        c->dispersing_acc = 0;
    }

    const uint8_t phase0 = c->phase;
    uint8_t phase = phase0;
    uint8_t motion = KE_STOP, update = KE_HOLD;

    /* ---- dispersion rule (dispersing or waiting robots) */
    const uint8_t dw = phase0 == PH_DISPERSING || phase0 == PH_WAITING;
    uint8_t move = dw && close;
    if (move) {
        phase = PH_DISPERSING;
        c->samples_taken = 0;
        c->iterations = 0;
    }
    if (decide)
        c->walk_motion = move ? random_walk(u[0]) : KE_STOP;
    else    /* between decisions a walking robot keeps its motion */
        move = phase0 == PH_DISPERSING && c->walk_motion != KE_STOP;
    if (move)
        motion = c->walk_motion;
    if (dw && far && phase0 == PH_DISPERSING)
        phase = PH_WAITING;
    uint8_t start = dw && far && phase0 == PH_WAITING && !dispersing_heard;
#if KE_PAPER_DISPERSION_ONLY
    start = 0;
#endif
    if (start)
        phase = c->samples_taken < KE_PAPER_INIT_SAMPLES ? PH_INIT_SAMPLES : PH_CONSENSUS;
    if (dw && !start && c->samples_taken == 0 && c->iterations == 0)
        update = KE_SAMPLE_RESTART;

    /* ---- a dispersing neighbour pauses averaging */
    if ((phase0 == PH_INIT_SAMPLES || phase0 == PH_CONSENSUS) && nb_dispersing)
        phase = PH_WAITING;

    /* ---- initial samples */
    uint8_t init = phase == PH_INIT_SAMPLES;
#if KE_PAPER_SAMPLE_STEPS > 1
    init = init && ((c->t - 1) % KE_PAPER_SAMPLE_STEPS) == 0;
#endif
    uint8_t init_done = 0;
    if (init) {
        update = c->samples_taken == 0 ? KE_SAMPLE_RESTART : KE_SAMPLE_MEAN;
        c->samples_taken++;
        if (c->samples_taken >= KE_PAPER_INIT_SAMPLES) {
            init_done = 1;
            phase = PH_CONSENSUS;
            c->credit_ms = KE_PAPER_DT_MS;
        }
    }

    /* ---- consensus iterations */
    if (phase == PH_CONSENSUS && !init_done) {
        if (tick(c)) {
#if KE_PAPER_WEIGHTS_FIRMWARE
            update = c->iterations < KE_PAPER_FMIX_ITERATIONS ? KE_FIRMWARE_MIX : KE_NEIGHBOURS;
#else
            update = KE_EQ1;
#endif
            c->iterations++;
        }
        if (c->iterations >= KE_PAPER_CONSENSUS_ITERATIONS) {
            phase = PH_PHOTOTAXIS;
            c->fresh = 1;
            c->unchanged = 0;
            c->turn_left = 0;
            c->forward_left = 0;
            c->credit_ms = KE_PAPER_DT_MS;
        }
    }

    /* ---- phototaxis (robots that were already in it) */
    if (phase0 == PH_PHOTOTAXIS) {
        motion = cbpt_step(c, s, zq, u[1]);
        if (tick(c) && !nb_not_sharing)
            update = KE_NEIGHBOURS;
    }

    c->phase = phase;
    a->motion = motion;
    a->update = update;
    a->signal = phase_signal[phase];
}
