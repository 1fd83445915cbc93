/* A trained PPO actor in integers (kilo_env/firmware/qnet.py is its numpy reference, which
 * this file matches bit for bit): per-input integer normalisation, int8 weights with a
 * per-row scale, int32 sums, a tanh table, and the most likely value of every action
 * component. The tables are in ke_weights.h (flash). */
#include "ke_contract.h"
#include "ke_weights.h"

static int16_t buf_a[KE_MLP_MAX_WIDTH];
static int16_t buf_b[KE_MLP_MAX_WIDTH];
static int32_t logits[KE_MLP_N_OUT];

void ke_ctl_reset(ke_ctl_t *c) {
    c->unused = 0;
}

static void quantise_input(const int16_t *obs, int16_t *x) {
    for (uint8_t j = 0; j < KE_MLP_N_IN; j++) {
        int16_t q = obs[j];
        int16_t lo = ke_rom_i16(&ke_in_lo[j]), hi = ke_rom_i16(&ke_in_hi[j]);
        if (q < lo) q = lo;
        if (q > hi) q = hi;
        int16_t d = (int16_t)(q - ke_rom_i16(&ke_in_c[j]));
        int16_t dlo = ke_rom_i16(&ke_in_dlo[j]), dhi = ke_rom_i16(&ke_in_dhi[j]);
        if (d < dlo) d = dlo;
        if (d > dhi) d = dhi;
        int32_t z = ((int32_t)d * ke_rom_i32(&ke_in_a[j]) + ke_rom_i32(&ke_in_b[j]))
                    >> ke_rom_u8(&ke_in_sh[j]);
        if (z > KE_MLP_ZCLIP) z = KE_MLP_ZCLIP;
        if (z < -KE_MLP_ZCLIP) z = -KE_MLP_ZCLIP;
        x[j] = (int16_t)z;
    }
}

static int16_t tanh_q(int32_t y) {
    uint32_t a = y < 0 ? (uint32_t)(-y) : (uint32_t)y;
    uint32_t idx = a >> KE_TANH_SHIFT;
    int16_t t;
    if (idx < KE_TANH_N - 1) {
        int16_t t0 = ke_rom_i16(&ke_tanh[idx]), t1 = ke_rom_i16(&ke_tanh[idx + 1]);
        int32_t frac = (int32_t)(a & ((1u << KE_TANH_SHIFT) - 1));
        t = (int16_t)(t0 + (((int32_t)(t1 - t0) * frac + (1L << (KE_TANH_SHIFT - 1)))
                            >> KE_TANH_SHIFT));
    } else {
        t = KE_TANH_ONE;
    }
    return y < 0 ? (int16_t)-t : t;
}

/* y = W x (int8 x int16 -> int32), requantised; tanh'd into out16, or raw into out32 */
static void dense(const int8_t *w, const int32_t *m, const int32_t *b, uint8_t rq,
                  uint16_t n_in, uint16_t n_out, uint8_t act, const int16_t *x, int16_t *out16,
                  int32_t *out32) {
    const int64_t half = rq ? ((int64_t)1 << (rq - 1)) : 0;
    for (uint16_t i = 0; i < n_out; i++) {
        const int8_t *row = w + i * n_in;
        int32_t acc = 0;
        for (uint16_t j = 0; j < n_in; j++)
            acc += (int32_t)(int16_t)ke_rom_i8(&row[j]) * x[j];
        int32_t y = (int32_t)(((int64_t)acc * ke_rom_i32(&m[i]) + half) >> rq)
                    + ke_rom_i32(&b[i]);
        if (act)
            out16[i] = tanh_q(y);
        else
            out32[i] = y;
    }
}

static uint8_t argmax(const int32_t *v, uint8_t n) {
    uint8_t best = 0;
    for (uint8_t i = 1; i < n; i++)
        if (v[i] > v[best])
            best = i;
    return best;
}

void ke_ctl_act(ke_ctl_t *c, const int16_t *obs, const uint16_t *u, ke_action_t *a) {
    (void)c;
    (void)u;
    int16_t *x = buf_a, *y = buf_b, *t;
    quantise_input(obs, x);
#define KE_LAYER(k, n_in, n_out, rq, act) \
    dense(ke_w##k, ke_m##k, ke_b##k, rq, n_in, n_out, act, x, y, logits); \
    t = x; x = y; y = t;
    KE_MLP_LAYERS(KE_LAYER)
#undef KE_LAYER
    (void)t;
    a->motion = argmax(logits, KE_MLP_SPLIT0);
    a->update = argmax(logits + KE_MLP_SPLIT0, KE_MLP_SPLIT1);
    a->signal = argmax(logits + KE_MLP_SPLIT0 + KE_MLP_SPLIT1, KE_MLP_SPLIT2);
}
