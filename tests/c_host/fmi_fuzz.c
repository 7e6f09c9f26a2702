/* fmi_fuzz: random FMI call sequences against one co-simulation FMU (FMI 2.0 or 3.0), from C,
 * no Python in the process; meant to run under valgrind.
 *
 *     fmi_fuzz DIR [--cycles N] [--seed S] [--calls K]
 *
 * Each cycle instantiates (sometimes with a wrong GUID, which must give NULL), makes K random
 * calls -- life-cycle calls in and out of order, get/set of known and unknown value references
 * with normal, NaN, infinite and huge values, doStep at the right and at wrong times and step
 * sizes, FMU state get/set/free, serialise and deserialise of intact, corrupted, truncated and
 * garbage buffers, Reset, NULL arguments -- and frees the instance, sometimes with FMU states
 * still allocated (FreeInstance must free them). Checked: every status is one of the FMI
 * statuses; once a doStep failed, the next doStep fails too until Reset or a restored state;
 * after Reset + initialisation, stepping gives the same outputs as a fresh instance. Prints a
 * summary; exit status 1 if a check failed.
 */
#include <math.h>
#include "fmu_host.h"

static unsigned long long rng_state;
static unsigned rnd(unsigned n) {  /* xorshift64*: reproducible from the seed */
    rng_state ^= rng_state >> 12; rng_state ^= rng_state << 25; rng_state ^= rng_state >> 27;
    return (unsigned)((rng_state * 2685821657736338717ULL) >> 33) % (n ? n : 1);
}

static long n_calls, n_error, n_bad, n_steps_ok, n_restored;
static void log2_cb(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String f, ...) {
    (void)e; (void)n; (void)s; (void)c; (void)f;
}
static void log3_cb(fmi3InstanceEnvironment e, fmi3Status s, fmi3String c, fmi3String m) { (void)e; (void)s; (void)c; (void)m; }

static int check(int st, const char *what) {
    n_calls++;
    if (st < 0 || st > 4) { fprintf(stderr, "%s returned %d, not an FMI status\n", what, st); n_bad++; }
    if (st >= 3) n_error++;
    return st;
}

static double random_value(void) {
    static const double special[] = {0.0, -1.0, 1.0, 1e300, -1e300, 0.5, 2.0, 10.0, 100.0};
    switch (rnd(16)) {
    case 0: return NAN;
    case 1: return rnd(2) ? INFINITY : -INFINITY;
    case 2: case 3: return special[rnd(9)];
    default: return 0.01 + (double)rnd(10000) / 5000.0;  /* mostly valid: the instance gets far */
    }
}

typedef struct {
    HostFMU *m;
    void *c;
    double t, h;
    int step_failed;
    void *states[3];
    char *buf;
    size_t nbuf;
} Run;

static unsigned random_vr(const Run *r) {
    if (rnd(10) == 0) return 100000u + rnd(1000);           /* unknown */
    if (rnd(10) == 0) return (unsigned)r->m->n + rnd(3);   /* just past the table (FMI 3: time) */
    return r->m->vars[rnd((unsigned)r->m->n)].vr;
}

static char random_type(void) { return rnd(4) == 0 ? 'I' : 'R'; }

#define F2(name) ((fmi2##name##TYPE *)host_sym(r->m, "fmi2" #name))
#define F3(name) ((fmi3##name##TYPE *)host_sym(r->m, "fmi3" #name))
#define V2 (r->m->version == 2)

static void do_step(Run *r) {
    double t = r->t, h = r->h;
    switch (rnd(40)) {
    case 0: t += 1.0; break;            /* off the FMU's time */
    case 1: h = -h; break;
    case 2: h = 0.0; break;
    case 3: h = NAN; break;
    case 4: h = 2 * h; break;          /* another step size: allowed (with a warning) */
    default: break;
    }
    int st;
    if (V2) st = check(F2(DoStep)(r->c, t, h, fmi2True), "DoStep");
    else {
        fmi3Boolean ev, term, early; fmi3Float64 last;
        st = check(F3(DoStep)(r->c, t, h, fmi3True, &ev, &term, &early, &last), "DoStep");
    }
    if (st <= 1) {
        if (r->step_failed) { fprintf(stderr, "DoStep succeeded after a failed DoStep\n"); n_bad++; }
        r->t = t + h;
        n_steps_ok++;
    } else r->step_failed = 1;
}

static void corrupt_and_deserialize(Run *r) {
    if (!r->buf) return;
    size_t n = r->nbuf;
    char *b = malloc(n ? n : 1);
    memcpy(b, r->buf, n);
    switch (rnd(4)) {
    case 0: break;                                      /* intact */
    case 1: if (n) b[rnd((unsigned)n)] ^= (char)(1 + rnd(255)); break;
    case 2: n = rnd((unsigned)n); break;                /* truncated */
    default: for (size_t i = 0; i < n; i++) b[i] = (char)rnd(256); break;
    }
    const int slot = (int)rnd(3);
    void *s = r->states[slot];
    if (V2) check(F2(DeSerializeFMUstate)(r->c, b, n, &s), "DeSerializeFMUstate");
    else check(F3(DeserializeFMUState)(r->c, (fmi3Byte *)b, n, &s), "DeserializeFMUState");
    r->states[slot] = s;
    free(b);
}

/* model-exchange and other calls a co-simulation instance must refuse or answer harmlessly */
static void other_call(Run *r) {
    double buf[16] = {0}, seed[4] = {1, 1, 1, 1}, out[4];
    unsigned vr[4];
    const unsigned n = rnd(4);
    for (unsigned i = 0; i < n; i++) vr[i] = random_vr(r);
    const size_t nx = rnd(12);
    if (V2) {
        fmi2EventInfo info;
        fmi2Boolean a, b;
        fmi2Status st;
        switch (rnd(10)) {
        case 0: check(F2(SetTime)(r->c, 0.5), "SetTime"); break;
        case 1: check(F2(GetDerivatives)(r->c, buf, nx), "GetDerivatives"); break;
        case 2: check(F2(SetContinuousStates)(r->c, buf, nx), "SetContinuousStates"); break;
        case 3: check(F2(EnterEventMode)(r->c), "EnterEventMode"); break;
        case 4: check(F2(NewDiscreteStates)(r->c, &info), "NewDiscreteStates"); break;
        case 5: check(F2(CompletedIntegratorStep)(r->c, fmi2True, &a, &b), "CompletedIntegratorStep"); break;
        case 6: check(F2(GetDirectionalDerivative)(r->c, vr, n, vr, n, seed, out), "GetDirectionalDerivative"); break;
        case 7: check(F2(GetStatus)(r->c, fmi2DoStepStatus, &st), "GetStatus"); break;
        case 8: check(F2(CancelStep)(r->c), "CancelStep"); break;
        default: check(F2(GetNominalsOfContinuousStates)(r->c, buf, nx), "GetNominalsOfContinuousStates"); break;
        }
    } else {
        fmi3Boolean a, b, c, d, e;
        fmi3Float64 t;
        size_t k;
        switch (rnd(10)) {
        case 0: check(F3(SetTime)(r->c, 0.5), "SetTime"); break;
        case 1: check(F3(GetContinuousStateDerivatives)(r->c, buf, nx), "GetContinuousStateDerivatives"); break;
        case 2: check(F3(SetContinuousStates)(r->c, buf, nx), "SetContinuousStates"); break;
        case 3: check(F3(EnterEventMode)(r->c), "EnterEventMode"); break;
        case 4: check(F3(UpdateDiscreteStates)(r->c, &a, &b, &c, &d, &e, &t), "UpdateDiscreteStates"); break;
        case 5: check(F3(EnterStepMode)(r->c), "EnterStepMode"); break;
        case 6: check(F3(GetDirectionalDerivative)(r->c, vr, n, vr, n, seed, n, out, n), "GetDirectionalDerivative"); break;
        case 7: check(F3(GetNumberOfContinuousStates)(r->c, &k), "GetNumberOfContinuousStates"); break;
        case 8: check(F3(EnterConfigurationMode)(r->c), "EnterConfigurationMode"); break;
        default: check(F3(GetNominalsOfContinuousStates)(r->c, buf, nx), "GetNominalsOfContinuousStates"); break;
        }
    }
}

static void one_call(Run *r) {
    unsigned vr[4];
    double x[4];
    int xi[4];
    const unsigned n = rnd(4);
    for (unsigned i = 0; i < n; i++) { vr[i] = random_vr(r); x[i] = random_value(); xi[i] = (int)rnd(5) - 2; }
    const int slot = (int)rnd(3);
    switch (rnd(24)) {
    case 0: if (V2) check(F2(SetupExperiment)(r->c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "SetupExperiment"); break;
    case 1:
        if (V2) check(F2(EnterInitializationMode)(r->c), "EnterInitializationMode");
        else check(F3(EnterInitializationMode)(r->c, fmi3False, 0.0, 0.0, fmi3False, 0.0), "EnterInitializationMode");
        r->t = 0.0;
        break;
    case 2:  /* an instance in the error state cannot leave initialisation: a success means a fresh start */
        if (check(V2 ? F2(ExitInitializationMode)(r->c) : F3(ExitInitializationMode)(r->c), "ExitInitializationMode") <= 1)
            r->step_failed = 0;
        break;
    case 3: case 4:
        if (random_type() == 'R') {
            if (V2) check(F2(SetReal)(r->c, vr, n, x), "SetReal"); else check(F3(SetFloat64)(r->c, vr, n, x, n), "SetFloat64");
        } else {
            if (V2) check(F2(SetInteger)(r->c, vr, n, xi), "SetInteger"); else check(F3(SetInt32)(r->c, vr, n, xi, n), "SetInt32");
        }
        break;
    case 5: case 6:
        if (random_type() == 'R') {
            if (V2) check(F2(GetReal)(r->c, vr, n, x), "GetReal"); else check(F3(GetFloat64)(r->c, vr, n, x, n), "GetFloat64");
        } else {
            if (V2) check(F2(GetInteger)(r->c, vr, n, xi), "GetInteger"); else check(F3(GetInt32)(r->c, vr, n, xi, n), "GetInt32");
        }
        break;
    case 7: case 8: case 9: case 19: case 20: case 21: do_step(r); break;
    case 10: {
        void *s = r->states[slot];
        if (V2) check(F2(GetFMUstate)(r->c, &s), "GetFMUstate"); else check(F3(GetFMUState)(r->c, &s), "GetFMUState");
        r->states[slot] = s;
        break;
    }
    case 11:
        if (r->states[slot]) {
            int st = V2 ? check(F2(SetFMUstate)(r->c, r->states[slot]), "SetFMUstate")
                        : check(F3(SetFMUState)(r->c, r->states[slot]), "SetFMUState");
            if (st <= 1) {  /* restored: time and error state are the snapshot's */
                r->step_failed = 0;
                n_restored++;
                double t = r->t;
                if (V2) { fmi2Real lt; if (F2(GetRealStatus)(r->c, fmi2LastSuccessfulTime, &lt) == fmi2OK) t = lt; }
                else {
                    for (int i = 0; i < r->m->n; i++)
                        if (!strcmp(r->m->vars[i].causality, "independent")) { F3(GetFloat64)(r->c, &r->m->vars[i].vr, 1, &t, 1); break; }
                }
                r->t = t;
            }
        }
        break;
    case 12: {
        void *s = r->states[slot];
        if (V2) check(F2(FreeFMUstate)(r->c, &s), "FreeFMUstate"); else check(F3(FreeFMUState)(r->c, &s), "FreeFMUState");
        r->states[slot] = s;
        break;
    }
    case 13:
        if (r->states[slot]) {
            size_t size = 0;
            int st = V2 ? check(F2(SerializedFMUstateSize)(r->c, r->states[slot], &size), "SerializedFMUstateSize")
                        : check(F3(SerializedFMUStateSize)(r->c, r->states[slot], &size), "SerializedFMUStateSize");
            if (st <= 1 && size < (1u << 24)) {
                free(r->buf);
                r->buf = malloc(size ? size : 1);
                r->nbuf = size;
                st = V2 ? check(F2(SerializeFMUstate)(r->c, r->states[slot], r->buf, size), "SerializeFMUstate")
                        : check(F3(SerializeFMUState)(r->c, r->states[slot], (fmi3Byte *)r->buf, size), "SerializeFMUState");
                if (st > 1) { free(r->buf); r->buf = NULL; }
            }
        }
        break;
    case 14: corrupt_and_deserialize(r); break;
    case 15: case 22:
        check(V2 ? F2(Reset)(r->c) : F3(Reset)(r->c), "Reset");
        r->step_failed = 0;
        r->t = 0.0;
        break;
    case 16: check(V2 ? F2(Terminate)(r->c) : F3(Terminate)(r->c), "Terminate"); break;
    case 17:  /* NULL arrays with a nonzero count */
        if (V2) check(F2(GetReal)(r->c, NULL, 1 + n, NULL), "GetReal(NULL)");
        else check(F3(GetFloat64)(r->c, NULL, 1 + n, NULL, 1 + n), "GetFloat64(NULL)");
        break;
    case 23: other_call(r); break;
    case 18:
        if (V2) check(F2(SetDebugLogging)(r->c, (fmi2Boolean)rnd(2), 0, NULL), "SetDebugLogging");
        else check(F3(SetDebugLogging)(r->c, (fmi3Boolean)rnd(2), 0, NULL), "SetDebugLogging");
        break;
    }
}

static void *instantiate(HostFMU *m, const char *guid, fmi2CallbackFunctions *cb) {
    char res[PATH_MAX + 32];
    host_resources(m, res, sizeof res);
    if (m->version == 2)
        return ((fmi2InstantiateTYPE *)host_sym(m, "fmi2Instantiate"))("fuzz", fmi2CoSimulation, guid, res, cb, fmi2False, fmi2False);
    return ((fmi3InstantiateCoSimulationTYPE *)host_sym(m, "fmi3InstantiateCoSimulation"))(
        "fuzz", guid, res, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL, log3_cb, NULL);
}

static void free_instance(HostFMU *m, void *c) {
    if (m->version == 2) ((fmi2FreeInstanceTYPE *)host_sym(m, "fmi2FreeInstance"))(c);
    else ((fmi3FreeInstanceTYPE *)host_sym(m, "fmi3FreeInstance"))(c);
}

/* outputs after initialisation and 5 steps of 0.01 s with all inputs at 0.125 */
static int reference_run(Run *r, double *out, int nmax) {
    if (V2) {
        if (F2(SetupExperiment)(r->c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > 1 || F2(EnterInitializationMode)(r->c) > 1 ||
            F2(ExitInitializationMode)(r->c) > 1) return -1;
    } else if (F3(EnterInitializationMode)(r->c, fmi3False, 0.0, 0.0, fmi3False, 0.0) > 1 || F3(ExitInitializationMode)(r->c) > 1)
        return -1;
    int k = 0;
    for (int step = 0; step < 5; step++) {
        for (int i = 0; i < r->m->n; i++) {
            const HostVar *v = &r->m->vars[i];
            if (strcmp(v->causality, "input") || v->type != 'R') continue;
            double u = 0.125;
            if (V2 ? F2(SetReal)(r->c, &v->vr, 1, &u) > 1 : F3(SetFloat64)(r->c, &v->vr, 1, &u, 1) > 1) return -1;
        }
        fmi3Boolean ev, term, early; fmi3Float64 last;
        if (V2 ? F2(DoStep)(r->c, step * 0.01, 0.01, fmi2True) > 1
               : F3(DoStep)(r->c, step * 0.01, 0.01, fmi3True, &ev, &term, &early, &last) > 1) return -1;
    }
    for (int i = 0; i < r->m->n && k < nmax; i++) {
        const HostVar *v = &r->m->vars[i];
        if (strcmp(v->causality, "output") || v->type != 'R') continue;
        if (V2 ? F2(GetReal)(r->c, &v->vr, 1, &out[k]) > 1 : F3(GetFloat64)(r->c, &v->vr, 1, &out[k], 1) > 1) return -1;
        k++;
    }
    return k;
}

int main(int argc, char **argv) {
    if (argc < 2) { fprintf(stderr, "usage: fmi_fuzz DIR [--cycles N] [--seed S] [--calls K]\n"); return 2; }
    long cycles = 1000, calls = 30;
    unsigned long long seed = 1;
    for (int i = 2; i + 1 < argc; i += 2) {
        if (!strcmp(argv[i], "--cycles")) cycles = atol(argv[i + 1]);
        else if (!strcmp(argv[i], "--seed")) seed = strtoull(argv[i + 1], NULL, 10);
        else if (!strcmp(argv[i], "--calls")) calls = atol(argv[i + 1]);
        else { fprintf(stderr, "fmi_fuzz: unknown option %s\n", argv[i]); return 2; }
    }
    rng_state = seed * 0x9E3779B97F4A7C15ULL + 1;
    HostFMU m;
    char err[1024];
    if (host_load(&m, argv[1], err, sizeof err)) { fprintf(stderr, "fmi_fuzz: %s\n", err); return 2; }
    fmi2CallbackFunctions cb = {log2_cb, calloc, free, NULL, NULL};
    double ref[256], again[256];
    long n_refused_guid = 0, n_leftover_states = 0;

    Run r0 = {&m, instantiate(&m, m.guid, &cb), 0.0, 0.01, 0, {0}, NULL, 0};
    if (!r0.c) { fprintf(stderr, "fmi_fuzz: instantiation failed\n"); return 1; }
    const int nref = reference_run(&r0, ref, 256);
    free_instance(&m, r0.c);
    if (nref < 0) { fprintf(stderr, "fmi_fuzz: the reference run failed\n"); return 1; }

    for (long cycle = 0; cycle < cycles; cycle++) {
        if (rnd(20) == 0) {
            void *bad = instantiate(&m, "{00000000-bad-guid}", &cb);
            n_refused_guid++;
            if (bad) { fprintf(stderr, "a wrong GUID was accepted\n"); n_bad++; free_instance(&m, bad); }
        }
        Run r = {&m, instantiate(&m, m.guid, &cb), 0.0, 0.01, 0, {0}, NULL, 0};
        if (!r.c) { fprintf(stderr, "instantiation failed in cycle %ld\n", cycle); n_bad++; continue; }
        if (rnd(2)) {  /* half the cycles start initialised, so most calls land in step mode */
            if (m.version == 2) {
                ((fmi2SetupExperimentTYPE *)host_sym(&m, "fmi2SetupExperiment"))(r.c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
                ((fmi2EnterInitializationModeTYPE *)host_sym(&m, "fmi2EnterInitializationMode"))(r.c);
                ((fmi2ExitInitializationModeTYPE *)host_sym(&m, "fmi2ExitInitializationMode"))(r.c);
            } else {
                ((fmi3EnterInitializationModeTYPE *)host_sym(&m, "fmi3EnterInitializationMode"))(r.c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
                ((fmi3ExitInitializationModeTYPE *)host_sym(&m, "fmi3ExitInitializationMode"))(r.c);
            }
        }
        for (long k = 0; k < calls; k++) one_call(&r);
        if (rnd(4) == 0) {  /* Reset must give a fresh instance */
            check(m.version == 2 ? ((fmi2ResetTYPE *)host_sym(&m, "fmi2Reset"))(r.c) : ((fmi3ResetTYPE *)host_sym(&m, "fmi3Reset"))(r.c), "Reset");
            if (reference_run(&r, again, 256) != nref || memcmp(ref, again, sizeof(double) * (size_t)nref)) {
                fprintf(stderr, "cycle %ld: after Reset the outputs differ from a fresh instance\n", cycle);
                n_bad++;
            }
        }
        for (int s = 0; s < 3; s++) {
            if (!r.states[s]) continue;
            if (rnd(2)) {  /* free some; leave the rest to FreeInstance */
                if (m.version == 2) ((fmi2FreeFMUstateTYPE *)host_sym(&m, "fmi2FreeFMUstate"))(r.c, &r.states[s]);
                else ((fmi3FreeFMUStateTYPE *)host_sym(&m, "fmi3FreeFMUState"))(r.c, &r.states[s]);
            } else n_leftover_states++;
        }
        free(r.buf);
        free_instance(&m, r.c);
    }
    host_unload(&m);
    printf("cycles=%ld calls=%ld error_statuses=%ld steps_ok=%ld states_restored=%ld wrong_guids=%ld "
           "states_left_to_free_instance=%ld violations=%ld\n",
           cycles, n_calls, n_error, n_steps_ok, n_restored, n_refused_guid, n_leftover_states, n_bad);
    return n_bad ? 1 : 0;
}
