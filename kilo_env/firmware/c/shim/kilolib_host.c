/* kilolib on the host: a scripted world for one robot, written for kilo_env (not kilolib).
 *
 * stdin (text):
 *   uid U                          the robot's kilo_uid
 *   hard N B1 .. BN                the next N bytes rand_hard() returns (then 42 again)
 *   init L                         the light during setup()
 *   step L N                       one control period: the light, then N messages
 *   msg UID DIST_MM ESTIMATE_Q SIGNAL
 * Every period runs KE_TICKS_PER_STEP ticks of 4 loop() calls (1 on its last tick, which
 * makes the control step); its messages arrive at its start; every 5th get_ambientlight()
 * returns -1 (as while a message is being received).
 * The firmware's trace (built with -DKE_TRACE) goes to stdout, one line per control step:
 *   obs v0 .. vD-1 u U0 U1 U2 act M U S est Q in N
 * (Q the estimate before the step's update, N the senders in its inbox.)
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "kilolib.h"
#include "ke_contract.h"

volatile uint32_t kilo_ticks;
volatile uint16_t kilo_tx_period = 3906;
uint16_t kilo_uid;
uint8_t kilo_turn_left = 70;
uint8_t kilo_turn_right = 70;
uint8_t kilo_straight_left = 65;
uint8_t kilo_straight_right = 65;
static void rx_none(message_t *m, distance_measurement_t *d) { (void)m; (void)d; }
static message_t *tx_none(void) { return 0; }
static void tx_ok_none(void) {}
message_rx_t kilo_message_rx = rx_none;
message_tx_t kilo_message_tx = tx_none;
message_tx_success_t kilo_message_tx_success = tx_ok_none;

static int16_t world_light;
static uint32_t light_calls;
static uint32_t rng_state = 0x2545F491u;
static uint8_t hard_bytes[64];
static int hard_n, hard_next;

void kilo_init(void) {}
void delay(uint16_t ms) { (void)ms; }
int16_t get_ambientlight(void) {
    return (++light_calls % 5 == 0) ? -1 : world_light;
}
int16_t get_voltage(void) { return 700; }
int16_t get_temperature(void) { return 300; }
void set_motors(uint8_t left, uint8_t right) { (void)left; (void)right; }
void spinup_motors(void) {}
void set_color(uint8_t color) { (void)color; }
uint8_t estimate_distance(const distance_measurement_t *d) { return (uint8_t)d->low_gain; }
uint8_t rand_hard(void) { return hard_next < hard_n ? hard_bytes[hard_next++] : 42; }
uint8_t rand_soft(void) {               /* xorshift32: a stand-in for kilolib's generator */
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return (uint8_t)(rng_state >> 24);
}
void rand_seed(uint8_t seed) { rng_state = 0x2545F491u ^ ((uint32_t)seed * 0x9E3779B9u); }
uint16_t message_crc(const message_t *msg) {   /* CRC-16/CCITT over data and type */
    uint16_t crc = 0xFFFF;
    const uint8_t *p = msg->data;
    for (int i = 0; i < 10; i++) {
        uint8_t b = i < 9 ? p[i] : msg->type;
        crc ^= (uint16_t)b << 8;
        for (int k = 0; k < 8; k++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

void ke_trace(const int16_t *obs, const uint16_t *u, const ke_action_t *a, uint16_t est_q,
              uint8_t inbox_n) {
    printf("obs");
    for (int j = 0; j < KE_OBS_DIM; j++)
        printf(" %d", obs[j]);
    printf(" u %u %u %u act %u %u %u est %u in %u\n", u[0], u[1], u[2], a->motion, a->update,
           a->signal, est_q, inbox_n);
}

static void run_period(void (*loop)(void)) {
    /* KE_TICKS_PER_STEP ticks; the control step falls on the one loop() call of the last */
    for (uint32_t t = 0; t < KE_TICKS_PER_STEP; t++) {
        kilo_ticks++;
        int calls = t + 1 == KE_TICKS_PER_STEP ? 1 : 4;
        for (int c = 0; c < calls; c++)
            loop();
    }
}

void kilo_start(void (*setup)(void), void (*loop)(void)) {
    char word[16];
    while (scanf("%15s", word) == 1) {
        if (strcmp(word, "uid") == 0) {
            unsigned v;
            if (scanf("%u", &v) != 1) exit(2);
            kilo_uid = (uint16_t)v;
        } else if (strcmp(word, "hard") == 0) {
            int n;
            unsigned b;
            if (scanf("%d", &n) != 1 || n < 0 || n > 64) exit(2);
            for (int i = 0; i < n; i++) {
                if (scanf("%u", &b) != 1 || b > 255) exit(2);
                hard_bytes[i] = (uint8_t)b;
            }
            hard_n = n;
            hard_next = 0;
        } else if (strcmp(word, "init") == 0) {
            int l;
            if (scanf("%d", &l) != 1) exit(2);
            world_light = (int16_t)l;
            setup();
        } else if (strcmp(word, "step") == 0) {
            int l, n;
            if (scanf("%d %d", &l, &n) != 2) exit(2);
            for (int i = 0; i < n; i++) {
                unsigned uid, dist, est, sig;
                if (scanf("%15s %u %u %u %u", word, &uid, &dist, &est, &sig) != 5) exit(2);
                message_t m;
                memset(&m, 0, sizeof m);
                m.type = NORMAL;
                m.data[0] = (uint8_t)(est & 0xFF);
                m.data[1] = (uint8_t)(est >> 8);
                m.data[2] = (uint8_t)sig;
                m.data[3] = (uint8_t)(uid & 0xFF);
                m.data[4] = (uint8_t)(uid >> 8);
                m.crc = message_crc(&m);
                distance_measurement_t d = { (int16_t)dist, (int16_t)dist };
                kilo_message_rx(&m, &d);
            }
            world_light = (int16_t)l;
            run_period(loop);
        } else {
            fprintf(stderr, "kilolib_host: unknown word %s\n", word);
            exit(2);
        }
    }
}
