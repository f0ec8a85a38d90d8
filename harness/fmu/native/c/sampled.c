/* Sample clocks, pipelines and the normal generator of the native sensor FMUs.
 *
 * The generator is xoshiro256** (D. Blackman, S. Vigna, public domain reference
 * algorithm) with its state filled by splitmix64 from the seed; normal deviates use the
 * Marsaglia polar method on 53-bit uniforms. The stream differs from numpy's PCG64,
 * its statistics (independent standard normals) are the same.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "sampled.h"

double clock_instant(const SampleClock *c, long long k) { return 0.0 + (double)k / c->rate_hz; }

int clock_due(SampleClock *c, double t, double h, double *instant) {
    double end = t + h - TIME_EPS;
    double next = clock_instant(c, c->k);
    if (!(next < end)) return 0;
    *instant = next;
    c->k += 1;
    return 1;
}

int pipeline_push(Pipeline *p, double t, const double value[PIPELINE_WIDTH]) {
    Sample *slot;
    if (p->count == p->capacity) {
        long long cap = p->capacity ? 2 * p->capacity : 16, k;
        Sample *items = (Sample *)malloc((size_t)cap * sizeof *items);
        if (items == NULL) return 1;
        for (k = 0; k < p->count; k++) items[k] = p->items[(p->head + k) % p->capacity];
        free(p->items);
        p->items = items;
        p->head = 0;
        p->capacity = cap;
    }
    slot = &p->items[(p->head + p->count) % p->capacity];
    slot->t = t;
    memcpy(slot->value, value, sizeof slot->value);
    p->count += 1;
    return 0;
}

int pipeline_pop_due(Pipeline *p, double t, Sample *out) {
    if (p->count == 0 || !(p->items[p->head].t <= t + TIME_EPS)) return 0;
    *out = p->items[p->head];
    p->head = (p->head + 1) % p->capacity;
    p->count -= 1;
    return 1;
}

int pipeline_copy(Pipeline *dst, const Pipeline *src) {
    *dst = *src;
    dst->items = NULL;
    if (src->capacity == 0) return 0;
    dst->items = (Sample *)malloc((size_t)src->capacity * sizeof *dst->items);
    if (dst->items == NULL) return 1;
    memcpy(dst->items, src->items, (size_t)src->capacity * sizeof *dst->items);
    return 0;
}

void pipeline_free(Pipeline *p) {
    free(p->items);
    memset(p, 0, sizeof *p);
}

void *sampled_state_copy(const void *src, size_t size, size_t pipeline_at) {
    char *c = (char *)calloc(1, size);
    if (c == NULL || src == NULL) return c;
    memcpy(c, src, size);
    if (pipeline_copy((Pipeline *)(c + pipeline_at),
                      (const Pipeline *)((const char *)src + pipeline_at)) != 0) {
        free(c);
        return NULL;
    }
    return c;
}

void sampled_state_free(void *state, size_t pipeline_at) {
    if (state == NULL) return;
    pipeline_free((Pipeline *)((char *)state + pipeline_at));
    free(state);
}

int sampled_faults_off(const Instance *inst, double dropout_prob, double latency_jitter_s,
                       double burst_scale) {
    if (dropout_prob == 0.0 && latency_jitter_s == 0.0 && burst_scale == 0.0) return 0;
    fmu_log(inst, fmi2Error,
            "%s: dropout_prob, latency_jitter_s and burst_scale must be 0 (fault injection "
            "is not implemented in the native FMU; use the Python FMU)",
            MODEL_IDENTIFIER);
    return 1;
}

static uint64_t splitmix64(uint64_t *x) {
    uint64_t z = (*x += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t next_u64(Rng *r) {
    uint64_t *s = r->s;
    uint64_t result = rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

void rng_seed(Rng *r, uint64_t seed) {
    uint64_t x = seed;
    int k;
    for (k = 0; k < 4; k++) r->s[k] = splitmix64(&x);
    r->has_spare = 0;
    r->spare = 0.0;
}

/* Uniform on [0, 1) with 53 random bits. */
static double uniform(Rng *r) { return (double)(next_u64(r) >> 11) * (1.0 / 9007199254740992.0); }

double rng_normal(Rng *r) {
    double u, v, s, m;
    if (r->has_spare) {
        r->has_spare = 0;
        return r->spare;
    }
    do {
        u = 2.0 * uniform(r) - 1.0;
        v = 2.0 * uniform(r) - 1.0;
        s = u * u + v * v;
    } while (s >= 1.0 || s == 0.0);
    m = sqrt(-2.0 * log(s) / s);
    r->spare = v * m;
    r->has_spare = 1;
    return u * m;
}
