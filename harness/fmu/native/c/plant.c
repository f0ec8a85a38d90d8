/* CapsulePlantNative: FEA-LUT pitch dynamics with hard stops (paper, section III-A).
 *
 *   I_p theta'' = alpha sum_k i_k tau_k(theta) - m g L cos(theta) - c_theta theta'
 *
 * The same computation, operation for operation, as components/plant.py (Plant) with
 * components/dynamics.py (pitch_acceleration, contact_acceleration) and
 * components/actuation.py (TorqueMap): fixed-step RK4 with sub-step substep_s and the
 * currents held over the communication step; tau_k(theta) is the not-a-knot cubic
 * spline of the committed FE table (spline.c, power basis per grid interval); the
 * unilateral contact law at theta_min and theta_max (rest when the net moment pushes
 * into the stop, impact with restitution e, a rebound slower than
 * max(1e-3 rad/s, e / (1 - e) a dt) ends in rest, a the net acceleration into the stop).
 * Outputs: theta, omega and the specific force at the capsule centre,
 * f_x = g sin(theta) - L theta'^2, f_z = g cos(theta) + L theta''.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "capsule_fmu.h"
#include "spline.h"

#define DEG_PER_RAD (180.0 / 3.14159265358979323846)

struct ModelState {
    double theta, omega, acc; /* rad, rad/s, rad/s^2 */
    int warned;               /* the out-of-table warning was logged */
    int not_finite;           /* the pitch angle became NaN or infinite */
};

ModelState *model_new(void) { return (ModelState *)calloc(1, sizeof(ModelState)); }

void model_free(ModelState *s) { free(s); }

ModelState *model_copy(const ModelState *s) {
    ModelState *c = model_new();
    if (c != NULL && s != NULL) *c = *s;
    return c;
}

int model_check(Instance *inst) {
    if (!(inst->v[VR_theta_min] < inst->v[VR_theta_max])) {
        fmu_log(inst, fmi2Error, "%s: parameter theta_min must be below theta_max",
                MODEL_IDENTIFIER);
        return 1;
    }
    if (!(inst->v[VR_theta_min] <= inst->v[VR_theta0] && inst->v[VR_theta0] <= inst->v[VR_theta_max])) {
        fmu_log(inst, fmi2Error,
                "%s: parameter theta0 = %.17g rad is outside the stops [theta_min, theta_max] = "
                "[%.17g, %.17g] rad",
                MODEL_IDENTIFIER, inst->v[VR_theta0], inst->v[VR_theta_min], inst->v[VR_theta_max]);
        return 1;
    }
    return 0;
}

/* sum_k i_k tau_k(theta), N m (before alpha); theta clamped to the table's range. */
static double moment(Instance *inst, double theta, const double cur[4]) {
    ModelState *s = inst->state;
    const double(*k)[4];
    double x, a, b, c, d;
    int seg;
    if (!isfinite(theta)) {
        s->not_finite = 1;
        return 0.0;
    }
    if (theta < SPLINE_KNOTS[0] || theta > SPLINE_KNOTS[SPLINE_N_KNOTS - 1]) {
        if (!s->warned) {
            fmu_log(inst, fmi2Warning,
                    "%s: pitch %.3f deg outside the table range [%.1f, %.1f] deg; clamped to "
                    "the nearest end",
                    MODEL_IDENTIFIER, theta * DEG_PER_RAD, SPLINE_KNOTS[0] * DEG_PER_RAD,
                    SPLINE_KNOTS[SPLINE_N_KNOTS - 1] * DEG_PER_RAD);
            s->warned = 1;
        }
        theta = theta < SPLINE_KNOTS[0] ? SPLINE_KNOTS[0] : SPLINE_KNOTS[SPLINE_N_KNOTS - 1];
    }
    if (SPLINE_UNIFORM_STEP != 0.0) {
        seg = (int)((theta - SPLINE_KNOTS[0]) / SPLINE_UNIFORM_STEP);
        if (seg > SPLINE_N_KNOTS - 2) seg = SPLINE_N_KNOTS - 2;
    } else {
        int lo = 0, hi = SPLINE_N_KNOTS - 2;
        while (lo < hi) {
            int mid = (lo + hi + 1) / 2;
            if (SPLINE_KNOTS[mid] <= theta)
                lo = mid;
            else
                hi = mid - 1;
        }
        seg = lo;
    }
    x = theta - SPLINE_KNOTS[seg];
    k = SPLINE_COEF[seg];
    a = k[0][0] * cur[0] + k[1][0] * cur[1] + k[2][0] * cur[2] + k[3][0] * cur[3];
    b = k[0][1] * cur[0] + k[1][1] * cur[1] + k[2][1] * cur[2] + k[3][1] * cur[3];
    c = k[0][2] * cur[0] + k[1][2] * cur[1] + k[2][2] * cur[2] + k[3][2] * cur[3];
    d = k[0][3] * cur[0] + k[1][3] * cur[1] + k[2][3] * cur[2] + k[3][3] * cur[3];
    return ((a * x + b) * x + c) * x + d;
}

/* theta'' (rad/s^2); RK stages may probe just past a stop: the table is read at the stop. */
static double acceleration(Instance *inst, double theta, double omega, const double cur[4]) {
    double lo = inst->v[VR_theta_min], hi = inst->v[VR_theta_max];
    double torque = moment(inst, theta < lo ? lo : theta > hi ? hi : theta, cur);
    return (inst->v[VR_alpha] * torque - PLANT_MGL * cos(theta) - inst->v[VR_c_theta] * omega) /
           PLANT_I_P;
}

/* At a stop, at rest, with the net moment pushing into the stop (contact_acceleration
 * with omega = 0 returns 0). */
static int resting(Instance *inst, const double cur[4]) {
    ModelState *s = inst->state;
    double lo = inst->v[VR_theta_min], hi = inst->v[VR_theta_max], acc;
    if (s->omega != 0.0 || (lo < s->theta && s->theta < hi)) return 0;
    acc = acceleration(inst, s->theta, 0.0, cur);
    if (s->theta <= lo && acc < 0.0) return 1;
    if (s->theta >= hi && acc > 0.0) return 1;
    return acc == 0.0;
}

static void publish(Instance *inst, const double cur[4]) {
    ModelState *s = inst->state;
    double th = s->theta, om = s->omega;
    s->acc = resting(inst, cur) ? 0.0 : acceleration(inst, th, om, cur);
    inst->v[VR_theta] = th;
    inst->v[VR_omega] = om;
    inst->v[VR_f_x] = GRAVITY * sin(th) - PLANT_L * om * om;
    inst->v[VR_f_z] = GRAVITY * cos(th) + PLANT_L * s->acc;
}

/* The outputs a sensor reads are finite (Plant._check_outputs): an absurd rate makes the
 * centripetal term L theta'^2 overflow, and the plant, not the sensor, is at fault. */
static int outputs_finite(const Instance *inst) {
    return isfinite(inst->v[VR_omega]) && isfinite(inst->v[VR_f_x]) && isfinite(inst->v[VR_f_z]);
}

int model_init(Instance *inst) {
    static const double zero[4] = {0.0, 0.0, 0.0, 0.0};
    ModelState *s = inst->state;
    memset(s, 0, sizeof *s);
    s->theta = inst->v[VR_theta0];
    s->omega = inst->v[VR_omega0];
    publish(inst, zero);
    if (!outputs_finite(inst)) {
        fmu_log(inst, fmi2Error,
                "%s: outputs not finite at the initial state (theta0, omega0): omega = %g rad/s",
                MODEL_IDENTIFIER, s->omega);
        return 1;
    }
    return 0;
}

/* The rebound speed below which an impact at stop ends in rest: PLANT_REST_SPEED, or
 * e / (1 - e) a dt with a the net acceleration into the stop at rest (Plant._rest_speed:
 * the clamp adds up to a dt of impact speed, so slower rebounds would repeat). */
static double rest_speed(Instance *inst, double stop, double dt, const double cur[4]) {
    double e = inst->v[VR_restitution], a, into, slow;
    if (e >= 1.0) return PLANT_REST_SPEED;
    a = acceleration(inst, stop, 0.0, cur);
    into = stop == inst->v[VR_theta_min] ? -a : a;
    slow = e / (1.0 - e) * into * dt;
    return slow > PLANT_REST_SPEED ? slow : PLANT_REST_SPEED;
}

int model_step(Instance *inst, double t, double h) {
    ModelState *s = inst->state;
    double cur[4], dt, lo = inst->v[VR_theta_min], hi = inst->v[VR_theta_max];
    double e = inst->v[VR_restitution];
    double n = ceil(h / inst->v[VR_substep_s] - 1e-9), j;
    cur[0] = inst->v[VR_i1];
    cur[1] = inst->v[VR_i2];
    cur[2] = inst->v[VR_i3];
    cur[3] = inst->v[VR_i4];
    if (n < 1.0) n = 1.0;
    dt = h / n;
    for (j = 0.0; j < n; j += 1.0) {
        double th, om, k1v, k2x, k2v, k3x, k3v, k4x, k4v;
        if (resting(inst, cur)) continue;
        th = s->theta;
        om = s->omega;
        k1v = acceleration(inst, th, om, cur);
        k2x = om + 0.5 * dt * k1v;
        k2v = acceleration(inst, th + 0.5 * dt * om, k2x, cur);
        k3x = om + 0.5 * dt * k2v;
        k3v = acceleration(inst, th + 0.5 * dt * k2x, k3x, cur);
        k4x = om + dt * k3v;
        k4v = acceleration(inst, th + dt * k3x, k4x, cur);
        th += dt / 6.0 * (om + 2 * k2x + 2 * k3x + k4x);
        om += dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v);
        if (th < lo || th > hi) {
            th = th < lo ? lo : hi;
            om = -e * om;
            if (fabs(om) < rest_speed(inst, th, dt, cur)) om = 0.0;
        }
        s->theta = th;
        s->omega = om;
        if (s->not_finite) break;
    }
    publish(inst, cur);
    if (s->not_finite) {
        fmu_log(inst, fmi2Error, "%s: pitch angle is not finite in the step from t = %.6f s",
                MODEL_IDENTIFIER, t);
        return 1;
    }
    if (!outputs_finite(inst)) {
        fmu_log(inst, fmi2Error, "%s: outputs not finite at t = %.6f s: omega = %g rad/s",
                MODEL_IDENTIFIER, t + h, s->omega);
        return 1;
    }
    return 0;
}
