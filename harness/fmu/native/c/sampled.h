/* Sample clocks, in-flight sample pipelines and the seeded normal generator of the
 * native sensor FMUs (the counterparts of components/base.py SampleClock and deliver). */
#ifndef CAPSULE_SAMPLED_H
#define CAPSULE_SAMPLED_H

#include <stddef.h>
#include <stdint.h>

#include "capsule_fmu.h"

#define TIME_EPS 1e-9 /* s: tolerance between a sample instant and a communication point */
#define PIPELINE_WIDTH 3

/* Sample instants k / rate_hz (s), k = 0, 1, 2, ...; k is the next sample not taken. */
typedef struct {
    double rate_hz;
    long long k;
} SampleClock;

double clock_instant(const SampleClock *c, long long k);
/* The next instant in [t, t + h) not yet taken (also earlier, skipped ones): 1 and
 * *instant set, the clock advanced; 0 when none is left. */
int clock_due(SampleClock *c, double t, double h, double *instant);

/* Samples in flight: (delivery time, up to PIPELINE_WIDTH values), oldest first. */
typedef struct {
    double t;
    double value[PIPELINE_WIDTH];
} Sample;

typedef struct {
    Sample *items;
    long long head, count, capacity;
} Pipeline;

/* Append a sample; 0 when fine, 1 when out of memory. */
int pipeline_push(Pipeline *p, double t, const double value[PIPELINE_WIDTH]);
/* Pop the oldest sample due at or before t (+ TIME_EPS) into *out: 1, else 0. */
int pipeline_pop_due(Pipeline *p, double t, Sample *out);
/* Deep copy into *dst (uninitialised); 0 when fine. */
int pipeline_copy(Pipeline *dst, const Pipeline *src);
void pipeline_free(Pipeline *p);

/* A sensor's ModelState of `size` bytes owns one resource, the Pipeline at byte offset
 * `pipeline_at`: its deep copy (NULL when out of memory) and its release. */
void *sampled_state_copy(const void *src, size_t size, size_t pipeline_at);
void sampled_state_free(void *state, size_t pipeline_at);

/* The sensor faults of components/faults.py are injected by the Python FMU only: 0 when
 * they are off, else 1 with one logged line naming the parameters. */
int sampled_faults_off(const Instance *inst, double dropout_prob, double latency_jitter_s,
                       double burst_scale);

/* xoshiro256** seeded through splitmix64; standard normals by the Marsaglia polar method. */
typedef struct {
    uint64_t s[4];
    int has_spare;
    double spare;
} Rng;

void rng_seed(Rng *r, uint64_t seed);
double rng_normal(Rng *r);

#endif
