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
    c->started = 0;
    c->d_acc = KE_D_NONE;
    c->samples_taken = 0;
    c->iterations = 0;
    c->sampling_ms = 0;
    c->credit_ms = 0;
    c->t = 0;
    c->fresh = 1;
    c->a_motion = KE_STOP;
    c->b_motion = KE_STOP;
    c->s_last = 0;
    c->e_last = 0;
    c->unchanged = 0;
    c->a_left = 0;
    c->b_left = 0;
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

/* Consensus starts afresh: samples, sampling time and iterations forgotten. */
static void restart_consensus(ke_ctl_t *c) {
    c->samples_taken = 0;
    c->sampling_ms = 0;
    c->iterations = 0;
}

static void cbpt_start(ke_ctl_t *c) {
    c->fresh = 1;
    c->unchanged = 0;
    c->a_left = 0;
    c->b_left = 0;
}

/* The plan: motion a for a_steps control steps, then b for b_steps. */
static void plan(ke_ctl_t *c, uint8_t a, uint16_t a_steps, uint8_t b, uint16_t b_steps) {
    c->a_motion = a;
    c->a_left = a_steps;
    c->b_motion = b;
    c->b_left = b_steps;
}

/* One CBPT step (kilo_env.baselines.motion.CBPT) with light s and estimate zq (x 32): a
 * robot whose plan has ended decides a new one, then follows it. */
static uint8_t cbpt_step(ke_ctl_t *c, int16_t s, int16_t zq, uint16_t u_turn) {
    int16_t e = (int16_t)(KE_ESTIMATE_SCALE * s - zq);
    if (e < 0)
        e = -e;
    if (c->fresh) {
        c->s_last = s;
        c->e_last = e;
        c->fresh = 0;
    }
    if (c->a_left == 0 && c->b_left == 0) {
        if (e < KE_PAPER_STOP_BAND_Q) {
            plan(c, KE_STOP, KE_PAPER_STOP_STEPS, KE_STOP, 0);
        } else {
            int16_t ds = s - c->s_last;
            if (ds < 0)
                ds = -ds;
            const uint8_t changed = ds > KE_PAPER_CHANGE_T;
            /* the error rose by more than the tolerance (x 32, in 32 bits: no overflow) */
            const uint8_t worse = changed && (int32_t)e - c->e_last > KE_PAPER_RISE_Q;
            if (worse)
                plan(c, KE_RIGHT, KE_PAPER_TURN_STEPS, KE_FORWARD, KE_PAPER_FORWARD_STEPS);
            if (changed) {
                c->s_last = s;
                c->e_last = e;
#if KE_PAPER_UNCHANGED_RESETS
                c->unchanged = 0;
#endif
            }
            if (!worse) {
                uint8_t lost = 0;
                if (!changed) {
                    /* Python adds the decision's seconds and compares with lost_s; here
                     * the count of such decisions (KE_PAPER_LOST_DECISIONS, exact) */
                    c->unchanged++;
                    lost = c->unchanged >= KE_PAPER_LOST_DECISIONS;
                }
                uint8_t side = (uint32_t)u_turn < KE_PAPER_P_RIGHT_U16 ? KE_RIGHT : KE_LEFT;
                plan(c, KE_FORWARD, KE_PAPER_DECISION_STEPS, side,
                     lost ? KE_PAPER_TURN_STEPS : 0);
                if (lost)
                    c->unchanged = 0;
            }
        }
    }
    if (c->a_left > 0) {
        c->a_left--;
        return c->a_motion;
    }
    if (c->b_left > 0) {
        c->b_left--;
        return c->b_motion;
    }
    return KE_STOP;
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
        restart_consensus(c);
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
    uint8_t frozen_start = 0;
#if KE_PAPER_DISPERSION_ONLY
#if KE_PAPER_DISPERSION_FREEZE
    frozen_start = start;    /* it stops in consensus and holds */
#endif
    start = 0;
#endif
    if (frozen_start)
        phase = PH_CONSENSUS;
    if (start || frozen_start)
        c->started = 1;
    if (start)
        phase = c->samples_taken < KE_PAPER_INIT_SAMPLES ? PH_INIT_SAMPLES : PH_CONSENSUS;
    uint8_t pristine = c->samples_taken == 0 && c->iterations == 0;
#if KE_PAPER_REENTRY_RESTARTS
    pristine = pristine && !c->started;    /* a re-entering robot holds until it measures */
#endif
    if (dw && !start && pristine)
        update = KE_SAMPLE_RESTART;

    /* ---- a dispersing neighbour sends a robot past dispersion back to waiting */
    uint8_t past = phase0 == PH_INIT_SAMPLES || phase0 == PH_CONSENSUS;
#if KE_PAPER_PHOTOTAXIS_PAUSES
    past = past || phase0 == PH_PHOTOTAXIS;
#endif
    if (past && nb_dispersing) {
        phase = PH_WAITING;
#if KE_PAPER_REENTRY_RESTARTS
        restart_consensus(c);
#endif
    }

    /* ---- initial samples: every sample instant within the step, one reading */
    uint8_t init_done = 0;
    if (phase == PH_INIT_SAMPLES) {
        c->sampling_ms += KE_PAPER_DT_MS;
        /* samples due: ceil(sampling time / sample period), at most INIT_SAMPLES */
        uint32_t due = (c->sampling_ms + (KE_PAPER_SAMPLE_MS - 1)) / KE_PAPER_SAMPLE_MS;
        if (due > KE_PAPER_INIT_SAMPLES)
            due = KE_PAPER_INIT_SAMPLES;
        if (due > c->samples_taken) {
            update = c->samples_taken == 0 ? KE_SAMPLE_RESTART : KE_SAMPLE_MEAN;
            c->samples_taken = (uint16_t)due;
        }
        if (c->samples_taken >= KE_PAPER_INIT_SAMPLES) {
            init_done = 1;
            phase = PH_CONSENSUS;
            c->credit_ms = KE_PAPER_FIRST_CREDIT_MS;
        }
    }

    /* ---- consensus iterations */
    uint8_t cons = phase == PH_CONSENSUS && !init_done;
#if KE_PAPER_DISPERSION_ONLY
    cons = 0;    /* the firmware's frozen robots hold */
#endif
    if (cons) {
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
            cbpt_start(c);
            c->credit_ms = KE_PAPER_DT_MS;
        }
    }

    /* ---- phototaxis (robots that were already in it and stay) */
    if (phase0 == PH_PHOTOTAXIS && phase == PH_PHOTOTAXIS) {
        motion = cbpt_step(c, s, zq, u[1]);
        if (tick(c) && !nb_not_sharing)
            update = KE_NEIGHBOURS;
    }

    c->phase = phase;
    a->motion = motion;
    a->update = update;
    a->signal = phase_signal[phase];
}
