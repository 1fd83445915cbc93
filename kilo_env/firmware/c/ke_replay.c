/* Host replay of recorded observations (no robot, no kilolib): reads
 *   "KER1", u16 robots, u32 steps, u16 obs_dim, then per step per robot
 *   obs_dim x int16 observation, 3 x u16 uniforms          (little endian)
 * from stdin, runs one controller per robot, and writes 3 bytes (motion, update, signal)
 * per robot-step to stdout. Built by `make host` (build/replay_host). */
#include <stdio.h>
#include <string.h>
#include "ke_contract.h"

#define MAX_ROBOTS 1024

static ke_ctl_t ctl[MAX_ROBOTS];

static int read_u16(uint16_t *v) {
    unsigned char b[2];
    if (fread(b, 1, 2, stdin) != 2)
        return 0;
    *v = (uint16_t)(b[0] | (b[1] << 8));
    return 1;
}

int main(void) {
    char magic[4];
    uint16_t robots, dim, lo, hi;
    if (fread(magic, 1, 4, stdin) != 4 || memcmp(magic, "KER1", 4) != 0) {
        fprintf(stderr, "replay_host: not a replay file\n");
        return 2;
    }
    if (!read_u16(&robots) || !read_u16(&lo) || !read_u16(&hi) || !read_u16(&dim)) {
        fprintf(stderr, "replay_host: short header\n");
        return 2;
    }
    uint32_t steps = (uint32_t)lo | ((uint32_t)hi << 16);
    if (dim != KE_OBS_DIM || robots > MAX_ROBOTS) {
        fprintf(stderr, "replay_host: obs_dim %u (firmware: %u), robots %u (max %u)\n",
                dim, KE_OBS_DIM, robots, MAX_ROBOTS);
        return 2;
    }
    for (uint16_t i = 0; i < robots; i++)
        ke_ctl_reset(&ctl[i]);
    int16_t obs[KE_OBS_DIM];
    uint16_t u[KE_DRAWS];
    for (uint32_t t = 0; t < steps; t++) {
        for (uint16_t i = 0; i < robots; i++) {
            for (uint16_t j = 0; j < KE_OBS_DIM; j++) {
                uint16_t v;
                if (!read_u16(&v)) {
                    fprintf(stderr, "replay_host: short input at step %u\n", (unsigned)t);
                    return 2;
                }
                obs[j] = (int16_t)v;
            }
            for (int k = 0; k < KE_DRAWS; k++)
                if (!read_u16(&u[k])) {
                    fprintf(stderr, "replay_host: short input at step %u\n", (unsigned)t);
                    return 2;
                }
            ke_action_t a;
            ke_ctl_act(&ctl[i], obs, u, &a);
            unsigned char out[3] = { a.motion, a.update, a.signal };
            fwrite(out, 1, 3, stdout);
        }
    }
    return 0;
}
