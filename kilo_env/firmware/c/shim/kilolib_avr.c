/* Empty stand-ins for kilolib on the ATmega328P: the firmware links without kilolib, so
 * avr-size measures the firmware's own code (kilolib's size is added in docs/FIRMWARE.md).
 * Not a working robot program. */
#include "kilolib.h"

volatile uint32_t kilo_ticks;
volatile uint16_t kilo_tx_period;
uint16_t kilo_uid;
uint8_t kilo_turn_left;
uint8_t kilo_turn_right;
uint8_t kilo_straight_left;
uint8_t kilo_straight_right;
message_rx_t kilo_message_rx;
message_tx_t kilo_message_tx;
message_tx_success_t kilo_message_tx_success;
static volatile uint8_t sink;

void kilo_init(void) {}
void kilo_start(void (*setup)(void), void (*loop)(void)) {
    setup();
    for (;;)
        loop();
}
void delay(uint16_t ms) { sink = (uint8_t)ms; }
int16_t get_ambientlight(void) { return (int16_t)sink; }
int16_t get_voltage(void) { return 0; }
int16_t get_temperature(void) { return 0; }
void set_motors(uint8_t left, uint8_t right) { sink = (uint8_t)(left ^ right); }
void spinup_motors(void) { sink = 0xFF; }
void set_color(uint8_t color) { sink = color; }
uint8_t estimate_distance(const distance_measurement_t *d) { return (uint8_t)d->low_gain; }
uint8_t rand_hard(void) { return sink; }
uint8_t rand_soft(void) { return sink; }
void rand_seed(uint8_t seed) { sink = seed; }
uint16_t message_crc(const message_t *msg) { return msg->data[0]; }
