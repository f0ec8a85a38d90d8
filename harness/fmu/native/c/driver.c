/* CurrentDriverNative: four coil current channels (NI 9505, paper III-B and IV-A).
 *
 * The same computation as components/driver.py (CurrentDriver):
 *  model = 0: first-order lag i' = (u_sat - i)/tau_c with the command saturated at
 *             +-i_max, integrated exactly over the step (zero-order hold);
 *  model = 1: coil L di/dt = v - R i driven by a PI current loop v = K_p e + K_i int e
 *             (K_p = L/tau_c, K_i = R/tau_c), |v| <= supply_v with anti-windup, the
 *             R-L response to the voltage held over each sub-step solved exactly.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "capsule_fmu.h"

struct ModelState {
    double i[4];     /* coil currents, A */
    double integ[4]; /* PI integrator states, A s */
};

ModelState *model_new(void) { return (ModelState *)calloc(1, sizeof(ModelState)); }

void model_free(ModelState *s) { free(s); }

ModelState *model_copy(const ModelState *s) {
    ModelState *c = model_new();
    if (c != NULL && s != NULL) *c = *s;
    return c;
}

int model_check(Instance *inst) {
    (void)inst;
    return 0;
}

static void publish(Instance *inst) {
    const ModelState *s = inst->state;
    inst->v[VR_i1] = s->i[0];
    inst->v[VR_i2] = s->i[1];
    inst->v[VR_i3] = s->i[2];
    inst->v[VR_i4] = s->i[3];
}

int model_init(Instance *inst) {
    memset(inst->state, 0, sizeof *inst->state);
    publish(inst);
    return 0;
}

/* Command k saturated at +-i_max, A. */
static double reference(const Instance *inst, int k) {
    static const int vr[4] = {VR_u1, VR_u2, VR_u3, VR_u4};
    double imax = inst->v[VR_i_max], u = inst->v[vr[k]];
    double r = -imax > u ? -imax : u;
    return imax < r ? imax : r;
}

static void step_rl(Instance *inst, double h) {
    ModelState *s = inst->state;
    double tau = inst->v[VR_tau_c], R = inst->v[VR_coil_r], L = inst->v[VR_coil_l];
    double supply = inst->v[VR_supply_v];
    double n = ceil(h / inst->v[VR_substep_s] - 1e-9), dt, kp, ki, decay;
    int k;
    if (n < 1.0) n = 1.0;
    dt = h / n;
    kp = L / tau;
    ki = R / tau;
    decay = exp(-R * dt / L);
    for (k = 0; k < 4; k++) {
        double ref = reference(inst, k), i = s->i[k], integ = s->integ[k], j;
        for (j = 0.0; j < n; j += 1.0) {
            double err = ref - i, v = kp * err + ki * integ, i_inf;
            if (fabs(v) >= supply) {
                v = copysign(supply, v);
                if (err * v <= 0.0) integ += err * dt; /* anti-windup */
            } else {
                integ += err * dt;
            }
            i_inf = v / R;
            i = i_inf + (i - i_inf) * decay;
        }
        s->i[k] = i;
        s->integ[k] = integ;
    }
}

int model_step(Instance *inst, double t, double h) {
    ModelState *s = inst->state;
    int k;
    (void)t;
    if (inst->v[VR_model] == 0.0) {
        double decay = exp(-h / inst->v[VR_tau_c]);
        for (k = 0; k < 4; k++) {
            double ref = reference(inst, k);
            s->i[k] = ref + (s->i[k] - ref) * decay;
        }
    } else {
        step_rl(inst, h);
    }
    publish(inst);
    return 0;
}
