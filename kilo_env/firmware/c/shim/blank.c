/* An empty kilolib program: its size, linked with kilolib_avr.c, is subtracted from the
 * firmware's to give the firmware's own part. */
#include "kilolib.h"

static void setup(void) {}
static void loop(void) {}

int main(void) {
    kilo_init();
    kilo_start(setup, loop);
    return 0;
}
