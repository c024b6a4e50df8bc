/* Stepper -> syringe -> chamber pressure dynamics as an FMI 2.0 co-simulation FMU.
 *
 * The same equations and iteration as devices/physics/chamber.py (the native model):
 *   stepper slews to the command at max_speed, clamped to [lower, upper] (steps);
 *   v_syr = volume_per_step * steps; v' = v_syr + (v - v_syr) exp(-h/tau);
 *   A e_max tanh(p/p_s) + V0 p/(p_atm + p) = v solved for p >= 0 by Newton; e = e_max tanh(p/p_s).
 * Units: steps, mm, mm^3, kPa, s. Thesis §4.3.1, §6.5.1 (Eq. 6.41 is the linear idealisation).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define GUID "{5b1e7f9a-3c2d-4e8f-9a61-c0ffee000641}"
#define N 3
#define NEWTON_MAX_ITER 60
#define NEWTON_RTOL 1e-7 /* on the step; quadratic convergence leaves ~1e-14 */

/* value references */
enum {
    VR_VPS = 0, VR_AREA = 1, VR_PATM = 2, VR_TAU = 3,
    VR_V0 = 4, VR_PS = 7, VR_EMAX = 10, VR_SPEED = 13, VR_LOWER = 16, VR_UPPER = 19,
    VR_INIT = 22, VR_CMD = 30, VR_STEPS = 40, VR_VOL = 43, VR_P = 46, VR_E = 49, VR_END = 52
};

typedef struct {
    fmi2Real r[VR_END];
    fmi2Real time;
    fmi2CallbackFunctions cb;
    fmi2String name;
    int initialized;
} Model;

static double solve_pressure(double v, double area, double emax, double ps, double v0,
                             double patm, double guess) {
    double ae = area * emax, p = guess > 0.0 ? guess : 0.0;
    int k;
    if (v <= 0.0) return 0.0;
    for (k = 0; k < NEWTON_MAX_ITER; k++) {
        double t = tanh(p / ps), q = patm + p;
        double g = ae * t + v0 * p / q - v;
        double dg = ae * (1.0 - t * t) / ps + v0 * patm / (q * q);
        double pn;
        if (!(dg > 0.0)) return p; /* beyond the air's capacity; the Python model rejects it */
        pn = p - g / dg;
        if (pn < 0.0) pn = 0.0;
        if (fabs(pn - p) <= NEWTON_RTOL * (1.0 + p)) return pn;
        p = pn;
    }
    return p;
}

static void update_outputs(Model *m) {
    int i;
    for (i = 0; i < N; i++) {
        m->r[VR_E + i] = m->r[VR_EMAX + i] * tanh(m->r[VR_P + i] / m->r[VR_PS + i]);
    }
}

static void set_defaults(Model *m) {
    static const double v0[N] = {1500.0, 1450.0, 1560.0};
    static const double ps[N] = {30.0, 27.0, 33.0};
    static const double em[N] = {16.0, 14.5, 17.5};
    int i;
    memset(m->r, 0, sizeof(m->r));
    m->r[VR_VPS] = 0.39980897711269586;
    m->r[VR_AREA] = 7.0685834705770345;
    m->r[VR_PATM] = 101.325;
    m->r[VR_TAU] = 0.15;
    for (i = 0; i < N; i++) {
        m->r[VR_V0 + i] = v0[i];
        m->r[VR_PS + i] = ps[i];
        m->r[VR_EMAX + i] = em[i];
        m->r[VR_SPEED + i] = 1000.0;
        m->r[VR_LOWER + i] = 0.0;
        m->r[VR_UPPER + i] = 1500.0;
    }
    m->time = 0.0;
    m->initialized = 0;
}

static void initialize(Model *m) {
    int i;
    for (i = 0; i < N; i++) {
        double s = m->r[VR_INIT + i];
        if (s < m->r[VR_LOWER + i]) s = m->r[VR_LOWER + i];
        if (s > m->r[VR_UPPER + i]) s = m->r[VR_UPPER + i];
        m->r[VR_STEPS + i] = s;
        m->r[VR_CMD + i] = s;
        m->r[VR_VOL + i] = m->r[VR_VPS] * s;
        m->r[VR_P + i] = solve_pressure(m->r[VR_VOL + i], m->r[VR_AREA], m->r[VR_EMAX + i],
                                        m->r[VR_PS + i], m->r[VR_V0 + i], m->r[VR_PATM], 0.0);
    }
    update_outputs(m);
    m->initialized = 1;
}

static void do_step(Model *m, double h) {
    double decay = m->r[VR_TAU] > 0.0 ? exp(-h / m->r[VR_TAU]) : 0.0;
    int i;
    for (i = 0; i < N; i++) {
        double pos = m->r[VR_STEPS + i], d = m->r[VR_SPEED + i] * h;
        double delta = m->r[VR_CMD + i] - pos, vsyr, v;
        if (delta > d) delta = d;
        if (delta < -d) delta = -d;
        pos = pos + delta;
        if (pos < m->r[VR_LOWER + i]) pos = m->r[VR_LOWER + i];
        if (pos > m->r[VR_UPPER + i]) pos = m->r[VR_UPPER + i];
        vsyr = m->r[VR_VPS] * pos;
        v = vsyr + (m->r[VR_VOL + i] - vsyr) * decay;
        m->r[VR_STEPS + i] = pos;
        m->r[VR_VOL + i] = v;
        m->r[VR_P + i] = solve_pressure(v, m->r[VR_AREA], m->r[VR_EMAX + i], m->r[VR_PS + i],
                                        m->r[VR_V0 + i], m->r[VR_PATM], m->r[VR_P + i]);
    }
    update_outputs(m);
}

static void log_error(Model *m, const char *msg) {
    if (m && m->cb.logger) m->cb.logger(m->cb.componentEnvironment, m->name, fmi2Error,
                                        "error", msg);
}

/* ------------------------------------------------------------------ common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String cats[]) {
    (void)c; (void)on; (void)n; (void)cats;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String location, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    Model *m;
    (void)location; (void)visible; (void)logging;
    if (type != fmi2CoSimulation) {
        if (cb && cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "error",
                                         "this FMU supports co-simulation only");
        return NULL;
    }
    if (!guid || strcmp(guid, GUID) != 0) {
        if (cb && cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "error",
                                         "GUID does not match modelDescription.xml");
        return NULL;
    }
    m = (Model *)calloc(1, sizeof(Model));
    if (!m) return NULL;
    if (cb) m->cb = *cb;
    m->name = name;
    set_defaults(m);
    return m;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDef, fmi2Real stop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    ((Model *)c)->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    initialize((Model *)c);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    set_defaults((Model *)c);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       fmi2Real value[]) {
    Model *m = (Model *)c;
    size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] >= VR_END) { log_error(m, "unknown value reference"); return fmi2Error; }
        value[i] = m->r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    Model *m = (Model *)c;
    size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] >= VR_END) { log_error(m, "unknown value reference"); return fmi2Error; }
        m->r[vr[i]] = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer v[]) {
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String v[]) {
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[]) {
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[]) {
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    Model *copy = (Model *)malloc(sizeof(Model));
    if (!copy) return fmi2Error;
    memcpy(copy, c, sizeof(Model));
    *s = copy;
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    memcpy(c, s, sizeof(Model));
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    (void)c;
    free(*s);
    *s = NULL;
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size) {
    (void)c; (void)s;
    *size = sizeof(Model);
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)c;
    if (n < sizeof(Model)) return fmi2Error;
    memcpy(b, s, sizeof(Model));
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s) {
    Model *copy;
    (void)c;
    if (n < sizeof(Model)) return fmi2Error;
    copy = (Model *)malloc(sizeof(Model));
    if (!copy) return fmi2Error;
    memcpy(copy, b, sizeof(Model));
    *s = copy;
    return fmi2OK;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return fmi2Error;
}

/* ------------------------------------------------------------ co-simulation functions */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)value;
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)value;
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Model *m = (Model *)c;
    (void)noSetPrior;
    if (!m->initialized) { log_error(m, "fmi2DoStep before initialization"); return fmi2Error; }
    if (!(h >= 0.0)) { log_error(m, "negative communication step"); return fmi2Error; }
    do_step(m, h);
    m->time = t + h;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    (void)c; (void)k; (void)v;
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    Model *m = (Model *)c;
    if (k == fmi2LastSuccessfulTime) { *v = m->time; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    (void)c; (void)k; (void)v;
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    (void)c; (void)k; (void)v;
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    (void)c; (void)k; (void)v;
    return fmi2Discard;
}
