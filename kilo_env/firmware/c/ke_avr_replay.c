/* The controller on the ATmega328P under simavr (no kilolib): replays the recorded inputs of
 * replay_data.h (written by kilo_env.firmware.build.write_replay_data) and prints over the
 * UART, one line per robot-step and a summary:
 *   A <motion> <update> <signal>
 *   T <max timer1 ticks of one ke_ctl_act (x 64 cycles)> S <stack bytes used>
 * then stops the simulator (sleep with interrupts off). */
#include <avr/io.h>
#include <avr/interrupt.h>
#include <avr/sleep.h>
#include "ke_contract.h"
#include "replay_data.h"

extern uint8_t __heap_start;
static ke_ctl_t ctl[KE_REPLAY_ROBOTS];

static void put(char c) {
    while (!(UCSR0A & (1 << UDRE0)))
        ;
    UDR0 = c;
}

static void put_u(uint32_t v) {
    char tmp[10];
    uint8_t n = 0;
    do {
        tmp[n++] = (char)('0' + v % 10);
        v /= 10;
    } while (v);
    while (n)
        put(tmp[--n]);
}

static void paint_stack(void) {
    uint8_t *p = &__heap_start;
    uint8_t *sp = (uint8_t *)SP;
    while (p < sp - 16)
        *p++ = 0xA5;
}

static uint16_t stack_used(void) {
    uint8_t *p = &__heap_start;
    while (p <= (uint8_t *)RAMEND && *p == 0xA5)
        p++;
    return (uint16_t)((uint8_t *)RAMEND + 1 - p);
}

int main(void) {
    paint_stack();
    UBRR0 = 3;
    UCSR0B = (1 << TXEN0);
    UCSR0C = (3 << UCSZ00);
    TCCR1A = 0;
    TCCR1B = (1 << CS11) | (1 << CS10);   /* timer1 at F_CPU / 64 */
    for (uint16_t i = 0; i < KE_REPLAY_ROBOTS; i++)
        ke_ctl_reset(&ctl[i]);
    int16_t obs[KE_OBS_DIM];
    uint16_t u[KE_DRAWS];
    uint16_t worst = 0;
    for (uint16_t t = 0; t < KE_REPLAY_STEPS; t++) {
        for (uint16_t i = 0; i < KE_REPLAY_ROBOTS; i++) {
            uint32_t row = (uint32_t)t * KE_REPLAY_ROBOTS + i;
            for (uint16_t j = 0; j < KE_OBS_DIM; j++)
                obs[j] = (int16_t)pgm_read_word(&ke_replay_obs[row * KE_OBS_DIM + j]);
            for (uint8_t k = 0; k < KE_DRAWS; k++)
                u[k] = pgm_read_word(&ke_replay_u[row * KE_DRAWS + k]);
            ke_action_t a;
            TCNT1 = 0;
            ke_ctl_act(&ctl[i], obs, u, &a);
            uint16_t dt = TCNT1;
            if (dt > worst)
                worst = dt;
            put('A'); put(' '); put_u(a.motion); put(' '); put_u(a.update); put(' ');
            put_u(a.signal); put('\n');
        }
    }
    put('T'); put(' '); put_u(worst); put(' '); put('S'); put(' '); put_u(stack_used());
    put('\n');
    cli();
    sleep_cpu();
    return 0;
}
