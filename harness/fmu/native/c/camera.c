/* CameraNative: pitch observation y_cam = theta + v_cam with sample-and-hold and latency
 * (paper II-A, III-C, IV-B).
 *
 * The same sampling as components/sensors.py (Camera): the camera acquires at
 * frame_rate_hz; each hold instant m / hold_rate_hz keeps the latest frame acquired at or
 * before it (one is grabbed at a hold instant that precedes every acquisition). That
 * value appears on theta_cam at the first communication point at or after
 * m / hold_rate_hz + latency_s, and `frame` then counts m + 1.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "capsule_fmu.h"
#include "sampled.h"

struct ModelState {
    SampleClock hold_clock, frame_clock;
    Rng rng;
    double last_frame_value; /* rad; NaN before the first acquisition */
    Pipeline pipeline;
    long long published;
};

ModelState *model_new(void) { return (ModelState *)calloc(1, sizeof(ModelState)); }

void model_free(ModelState *s) { sampled_state_free(s, offsetof(ModelState, pipeline)); }

ModelState *model_copy(const ModelState *s) {
    return (ModelState *)sampled_state_copy(s, sizeof *s, offsetof(ModelState, pipeline));
}

int model_check(Instance *inst) {
    return sampled_faults_off(inst, inst->v[VR_dropout_prob], inst->v[VR_latency_jitter_s],
                              inst->v[VR_burst_scale]);
}

int model_init(Instance *inst) {
    ModelState *s = inst->state;
    pipeline_free(&s->pipeline);
    memset(s, 0, sizeof *s);
    s->hold_clock.rate_hz = inst->v[VR_hold_rate_hz];
    s->frame_clock.rate_hz = inst->v[VR_frame_rate_hz];
    rng_seed(&s->rng, (uint64_t)inst->v[VR_seed]);
    s->last_frame_value = NAN;
    inst->v[VR_theta_cam] = 0.0;
    inst->v[VR_frame] = 0.0;
    return 0;
}

static void acquire(Instance *inst) {
    ModelState *s = inst->state;
    s->last_frame_value = inst->v[VR_theta] + inst->v[VR_noise] * rng_normal(&s->rng);
}

/* The next acquisition instant in [t, t + h) at or before `limit`: 1 and the clock
 * advanced, else 0. */
static int frame_due(SampleClock *c, double t, double h, double limit) {
    double next = clock_instant(c, c->k);
    if (!(next < t + h - TIME_EPS && next <= limit)) return 0;
    c->k += 1;
    return 1;
}

int model_step(Instance *inst, double t, double h) {
    ModelState *s = inst->state;
    double hold, value[PIPELINE_WIDTH] = {0.0, 0.0, 0.0};
    Sample out;
    while (clock_due(&s->hold_clock, t, h, &hold)) {
        while (frame_due(&s->frame_clock, t, h, hold + TIME_EPS)) acquire(inst);
        if (isnan(s->last_frame_value)) acquire(inst); /* hold before any acquisition */
        value[0] = s->last_frame_value;
        if (pipeline_push(&s->pipeline, hold + inst->v[VR_latency_s], value) != 0) {
            fmu_log(inst, fmi2Error, "%s: out of memory at t = %.6f s", MODEL_IDENTIFIER, t);
            return 1;
        }
    }
    while (frame_due(&s->frame_clock, t, h, INFINITY)) acquire(inst);
    while (pipeline_pop_due(&s->pipeline, t, &out)) {
        s->published += 1;
        inst->v[VR_theta_cam] = out.value[0];
        inst->v[VR_frame] = (double)s->published;
    }
    return 0;
}
