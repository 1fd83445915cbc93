/* A trained PPO actor in integers (kilo_env/firmware/qnet.py is its numpy reference, which
 * this file matches bit for bit): relative levels if the policy saw them, per-input integer
 * normalisation, int8 weights with a per-row scale, int32 sums, a tanh table, and for every
 * action component its most likely value or (a sampled component) a draw from its softmax
 * with the step's uniform. The tables are in ke_weights.h (flash). */
#include "ke_contract.h"
#include "ke_weights.h"

static int16_t buf_a[KE_MLP_MAX_WIDTH];
static int16_t buf_b[KE_MLP_MAX_WIDTH];
static int32_t logits[KE_MLP_N_OUT];

void ke_ctl_reset(ke_ctl_t *c) {
    c->unused = 0;
}

static void quantise_input(const int16_t *obs, int16_t *x) {
    for (uint16_t j = 0; j < KE_MLP_N_IN; j++) {
        int32_t q = obs[j];
#if KE_MLP_RELATIVE
        int16_t ref = ke_rom_i16(&ke_in_ref[j]), gate = ke_rom_i16(&ke_in_gate[j]);
        q *= ke_rom_i8(&ke_in_mul[j]);
        if (ref >= 0) q -= obs[ref];
        if (gate >= 0 && obs[gate] == 0) q = 0;
#endif
        int16_t lo = ke_rom_i16(&ke_in_lo[j]), hi = ke_rom_i16(&ke_in_hi[j]);
        if (q < lo) q = lo;
        if (q > hi) q = hi;
        int32_t d = q - ke_rom_i16(&ke_in_c[j]);
        int16_t dlo = ke_rom_i16(&ke_in_dlo[j]), dhi = ke_rom_i16(&ke_in_dhi[j]);
        if (d < dlo) d = dlo;
        if (d > dhi) d = dhi;
        int32_t z = (d * ke_rom_i32(&ke_in_a[j]) + ke_rom_i32(&ke_in_b[j]))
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

#if KE_MLP_ANY_SAMPLED
/* 32768 exp(-d / 65536) of a logit gap d >= 0, the table with linear interpolation */
static uint16_t exp_q(uint32_t d) {
    uint32_t idx = d >> KE_EXP_SHIFT;
    if (idx >= KE_EXP_N - 1)
        return 0;
    uint16_t t0 = ke_rom_u16(&ke_exp[idx]), t1 = ke_rom_u16(&ke_exp[idx + 1]);
    uint32_t frac = d & ((1UL << KE_EXP_SHIFT) - 1);
    return (uint16_t)(t0 - (uint16_t)(((uint32_t)(t0 - t1) * frac
                                       + (1UL << (KE_EXP_SHIFT - 1))) >> KE_EXP_SHIFT));
}

/* a draw from the softmax of v[0..n) with the 16-bit uniform u */
static uint8_t sample(const int32_t *v, uint8_t n, uint16_t u) {
    int32_t top = v[argmax(v, n)];
    uint32_t w[KE_MLP_N_OUT], total = 0;
    for (uint8_t i = 0; i < n; i++) {
        w[i] = exp_q((uint32_t)(top - v[i]));
        total += w[i];
    }
    uint32_t thr = (uint32_t)(((uint64_t)u * total) >> 16), run = 0;
    for (uint8_t i = 0; i < n; i++) {
        run += w[i];
        if (run > thr)
            return i;
    }
    return n - 1;
}
#define KE_PICK(k, v, n) (KE_MLP_SAMPLED##k ? sample(v, n, u[k]) : argmax(v, n))
#else
#define KE_PICK(k, v, n) argmax(v, n)
#endif

void ke_ctl_act(ke_ctl_t *c, const int16_t *obs, const uint16_t *u, ke_action_t *a) {
    (void)c;
#if !KE_MLP_ANY_SAMPLED
    (void)u;
#endif
    int16_t *x = buf_a, *y = buf_b, *t;
    quantise_input(obs, x);
#define KE_LAYER(k, n_in, n_out, rq, act) \
    dense(ke_w##k, ke_m##k, ke_b##k, rq, n_in, n_out, act, x, y, logits); \
    t = x; x = y; y = t;
    KE_MLP_LAYERS(KE_LAYER)
#undef KE_LAYER
    (void)t;
    a->motion = KE_PICK(0, logits, KE_MLP_SPLIT0);
    a->update = KE_PICK(1, logits + KE_MLP_SPLIT0, KE_MLP_SPLIT1);
    a->signal = KE_PICK(2, logits + KE_MLP_SPLIT0 + KE_MLP_SPLIT1, KE_MLP_SPLIT2);
}
