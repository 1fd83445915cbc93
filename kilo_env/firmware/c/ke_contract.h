/* kilo_env firmware: the observation contract shared by the simulation and the robot.
 *
 * Generated projects include this file; the numbers it needs (observation offsets, the
 * controller's parameters) are in ke_config.h, written by `kilo-env export`.
 *
 * The robot's observation is KE_OBS_DIM int16 values in the env's slot order; slot j holds
 * an integer whose meaning is the env's float slot times a fixed denominator
 * (docs/FIRMWARE.md, kilo_env/firmware/contract.py):
 *
 *   light          ADC units 0..1023              (env: light / 1023)
 *   light_change   light - previous light          (env: change / 1023)
 *   estimate       own estimate x 32, 0..32736    (env: estimate / 1023)
 *   clock          control steps since start      (env: min(t / episode length, 1))
 *   heard          neighbours heard, at most K    (env: min(n / K, 1))
 *   last_*         one-hot 0/1
 *   nbK_present    0/1
 *   nbK_distance   whole mm, at most 1.5 r_comm   (env: min(d / r_comm, 1.5))
 *   nbK_estimate   its estimate x 32 (as sent)    (env: estimate / 1023)
 *   nbK_signal_*   one-hot 0/1
 *
 * No dynamic memory anywhere; every piece of state lives in one struct.
 */
#ifndef KE_CONTRACT_H
#define KE_CONTRACT_H

#include <stdint.h>
#include "ke_config.h"

#ifdef __AVR__
#include <avr/pgmspace.h>
#define KE_ROM PROGMEM
#define ke_rom_i8(p) ((int8_t)pgm_read_byte(p))
#define ke_rom_u8(p) ((uint8_t)pgm_read_byte(p))
#define ke_rom_i16(p) ((int16_t)pgm_read_word(p))
#define ke_rom_u16(p) ((uint16_t)pgm_read_word(p))
#define ke_rom_i32(p) ((int32_t)pgm_read_dword(p))
#else
#define KE_ROM
#define ke_rom_i8(p) (*(const int8_t *)(p))
#define ke_rom_u8(p) (*(const uint8_t *)(p))
#define ke_rom_i16(p) (*(const int16_t *)(p))
#define ke_rom_u16(p) (*(const uint16_t *)(p))
#define ke_rom_i32(p) (*(const int32_t *)(p))
#endif

/* the action vocabulary (kilo_env/actions.py) */
enum { KE_STOP = 0, KE_FORWARD = 1, KE_LEFT = 2, KE_RIGHT = 3 };
enum {
    KE_HOLD = 0, KE_SAMPLE_RESTART = 1, KE_SAMPLE_MEAN = 2, KE_EQ1 = 3, KE_NEIGHBOURS = 4,
    KE_FIRMWARE_MIX = 5
};

typedef struct {
    uint8_t motion;
    uint8_t update;
    uint8_t signal;
} ke_action_t;

#define KE_ESTIMATE_SCALE 32      /* payload / observation estimate steps per sensor unit */
#define KE_LIGHT_MAX 1023
#define KE_DRAWS 3                /* 16-bit uniforms the controller takes per step */

/* ------------------------------------------------------------------ the controller */
#if KE_POLICY_PAPER
typedef struct {
    uint8_t phase;
    uint8_t walk_motion;
    uint8_t heard_acc;
    uint8_t dispersing_acc;
    uint8_t started;              /* has started consensus at least once */
    uint16_t d_acc;               /* mm; KE_D_NONE if nothing heard */
    uint16_t samples_taken;
    uint16_t iterations;
    uint32_t sampling_ms;         /* time spent taking the initial samples */
    int32_t credit_ms;
    uint32_t t;                   /* control steps since reset */
    /* consensus-based phototaxis: the plan is a_motion for a_left steps, then b_motion */
    uint8_t fresh;
    uint8_t a_motion;
    uint8_t b_motion;
    int16_t s_last;               /* light */
    int16_t e_last;               /* |32 light - estimate_q| */
    uint16_t unchanged;           /* unchanged-light decisions since the last random turn */
    uint16_t a_left;
    uint16_t b_left;
} ke_ctl_t;
#else
typedef struct {
    uint8_t unused;               /* a feed-forward policy keeps no state */
} ke_ctl_t;
#endif

#define KE_D_NONE 0xFFFFu

void ke_ctl_reset(ke_ctl_t *c);
/* The action for observation `obs` (KE_OBS_DIM values) and uniforms u[0..2] (each
 * U / 65536 in [0, 1)). */
void ke_ctl_act(ke_ctl_t *c, const int16_t *obs, const uint16_t *u, ke_action_t *a);

/* ------------------------------------------------------------------ what was heard */
typedef struct {
    uint16_t uid;
    uint16_t estimate_q;          /* x 32 */
    uint8_t dist_mm;
    uint8_t signal;
} ke_nb_t;

typedef struct {
    ke_nb_t nb[KE_NB_CAP];
    uint8_t n;
} ke_heard_t;

/* Remember a message of `uid` (its latest message replaces an earlier one). */
void ke_heard_add(ke_heard_t *h, uint16_t uid, uint8_t dist_mm, uint16_t estimate_q,
                  uint8_t signal);
/* Sort by distance (nearest first; equal distances keep arrival order). */
void ke_heard_sort(ke_heard_t *h);

/* The observation from the robot's readings (h sorted, see ke_heard_sort). */
void ke_build_obs(int16_t *obs, int16_t light, int16_t light_prev, uint16_t estimate_q,
                  uint16_t steps, const ke_action_t *last, const ke_heard_t *h);

/* ------------------------------------------------------------------ the inbox */
/* What the averaging rules use, as the env's kilo_env.inbox: the latest estimate of each
 * sender heard since the robot last changed its estimate (every rule but HOLD), the first
 * KE_NB_CAP senders only. Filled message by message (the receive callback), unlike the
 * step's heard table it survives HOLD steps. */
typedef struct {
    uint16_t uid;
    uint16_t estimate_q;          /* x 32 */
    uint8_t fresh;                /* heard since the last ke_inbox_take */
} ke_sender_t;

typedef struct {
    ke_sender_t s[KE_NB_CAP];
    uint8_t n;
} ke_inbox_t;

/* A message of `uid`: a listed sender's value is replaced; a new one is listed if there is
 * room (later new senders are dropped until the inbox is emptied). */
void ke_inbox_add(ke_inbox_t *b, uint16_t uid, uint16_t estimate_q);
/* The senders listed now and the sum of their estimates x 256, for ke_estimate_update;
 * every listed sender is marked as taken. */
void ke_inbox_take(ke_inbox_t *b, uint8_t *n, int32_t *sum);
/* After a rule but HOLD: forget the taken senders (those heard again since stay). */
void ke_inbox_drop_taken(ke_inbox_t *b);

/* ------------------------------------------------------------------ the estimate */
typedef struct {
    int32_t z;                    /* estimate x 256 */
    uint16_t count;               /* samples in the running mean */
} ke_estimate_t;

void ke_estimate_init(ke_estimate_t *e, int16_t light);
/* Apply update rule `rule` (KE_HOLD ...) with sample `light` and the inbox's `n` senders
 * whose estimates x 256 sum to `sum` (ke_inbox_take). */
void ke_estimate_update(ke_estimate_t *e, uint8_t rule, int16_t light, uint8_t n,
                        int32_t sum);
/* The estimate as it is observed and sent: round(32 z), 0..32736. */
uint16_t ke_estimate_q(const ke_estimate_t *e);

#endif
