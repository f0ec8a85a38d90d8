/* ImuNative: ICM-20948 gyro and accelerometer at the capsule centre (paper II-C, III-C).
 *
 * The same sampling as components/sensors.py (Imu): at each instant t_k = k / rate_hz
 *   y_g = omega + b_g + n_g,        b_g(t_k+1) = b_g(t_k) + sigma_w sqrt(dt) w_k
 *   [a_x, a_z] = [f_x, f_z] + [o_x, o_z] + n_a   (o: the zero-g offsets acc_offset_x, _z)
 * with n_g, n_a, w_k independent standard normals times their standard deviations
 * (four per sample, from the generator seeded by `seed`). Sample k appears on the
 * outputs at the first communication point at or after t_k + latency_s and holds
 * until the next; `sample` counts the samples delivered.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "capsule_fmu.h"
#include "sampled.h"

struct ModelState {
    SampleClock clock;
    Rng rng;
    double bias; /* b_g, rad/s */
    Pipeline pipeline;
    long long delivered;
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
    s->clock.rate_hz = inst->v[VR_rate_hz];
    rng_seed(&s->rng, (uint64_t)inst->v[VR_seed]);
    s->bias = inst->v[VR_gyro_bias0];
    inst->v[VR_gyro] = 0.0;
    inst->v[VR_acc_x] = 0.0;
    inst->v[VR_acc_z] = GRAVITY;
    inst->v[VR_sample] = 0.0;
    return 0;
}

int model_step(Instance *inst, double t, double h) {
    ModelState *s = inst->state;
    double dt = 1.0 / inst->v[VR_rate_hz], instant;
    Sample out;
    while (clock_due(&s->clock, t, h, &instant)) {
        double n[4], sample[PIPELINE_WIDTH];
        int k;
        for (k = 0; k < 4; k++) n[k] = rng_normal(&s->rng);
        sample[0] = inst->v[VR_omega] + s->bias + inst->v[VR_gyro_noise] * n[0];
        sample[1] = inst->v[VR_f_x] + inst->v[VR_acc_offset_x] + inst->v[VR_acc_noise] * n[1];
        sample[2] = inst->v[VR_f_z] + inst->v[VR_acc_offset_z] + inst->v[VR_acc_noise] * n[2];
        if (pipeline_push(&s->pipeline, instant + inst->v[VR_latency_s], sample) != 0) {
            fmu_log(inst, fmi2Error, "%s: out of memory at t = %.6f s", MODEL_IDENTIFIER, t);
            return 1;
        }
        s->bias += inst->v[VR_gyro_bias_walk] * sqrt(dt) * n[3];
    }
    while (pipeline_pop_due(&s->pipeline, t, &out)) {
        s->delivered += 1;
        inst->v[VR_gyro] = out.value[0];
        inst->v[VR_acc_x] = out.value[1];
        inst->v[VR_acc_z] = out.value[2];
        inst->v[VR_sample] = (double)s->delivered;
    }
    return 0;
}
