/* fmu_runner: run one co-simulation FMU (FMI 2.0 or 3.0) from C, no Python in the process.
 *
 *     fmu_runner DIR [--steps N] [--step H] [--start T0] [--inputs CSV] [--platform FOLDER] [-v]
 *                [NAME=VALUE ...]
 *
 * DIR is the extracted FMU. NAME=VALUE sets a variable before initialisation (Real/Float64,
 * Integer/Int32, Boolean true/false/1/0). The FMU is initialised at T0 (default 0), stepped N
 * times (default: from the DefaultExperiment is not read: 100) with step H (default 0.01) on the
 * grid t_n = T0 + n H, and after initialisation and after each step every output (Real/Float64,
 * Integer/Int32) is printed as CSV with %.17g: "time,<outputs...>". FMU messages go to stderr
 * (errors and warnings always, everything with -v). Exit status 0 on success, 1 when an FMI call
 * fails (the message names it), 2 on a usage error.
 *
 * --inputs CSV: a header "time,NAME,..." and one row per communication point; row n's values are
 * set just before doStep(t_n, h) (after the outputs at t_n are printed); the time column must be
 * t_n within 1e-9 (1 + |t_n|). --platform FOLDER loads binaries/FOLDER/ instead of the host's own
 * platform folder. Builds for Linux (x86_64, aarch64) and Windows (mingw-w64): tests/c_host/README.md.
 */
#include <math.h>
#include "fmu_host.h"

static int verbose = 0;

static void log2_cb(fmi2ComponentEnvironment env, fmi2String name, fmi2Status st, fmi2String cat, fmi2String fmt, ...) {
    (void)env;
    if (st == fmi2OK && !verbose) return;
    char buf[2048];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt ? fmt : "", ap);
    va_end(ap);
    fprintf(stderr, "[%s] status %d %s: %s\n", name ? name : "", (int)st, cat ? cat : "", buf);
}

static void log3_cb(fmi3InstanceEnvironment env, fmi3Status st, fmi3String cat, fmi3String msg) {
    (void)env;
    if (st == fmi3OK && !verbose) return;
    fprintf(stderr, "[fmu] status %d %s: %s\n", (int)st, cat ? cat : "", msg ? msg : "");
}

#define CALL(expr, what) do { int st_ = (int)(expr); if (st_ > 1) { \
    fprintf(stderr, "fmu_runner: %s returned status %d\n", what, st_); rc = 1; goto done; } } while (0)

static int usage(void) {
    fprintf(stderr, "usage: fmu_runner DIR [--steps N] [--step H] [--start T0] [--inputs CSV] [--platform FOLDER] [-v] [NAME=VALUE ...]\n");
    return 2;
}

/* The input table of --inputs: names (the header after "time") and rows x (1 + names) values. */
typedef struct { char names[64][256]; int ncol; double *v; long nrow; } Inputs;

static int read_inputs(const char *path, Inputs *in) {
    memset(in, 0, sizeof *in);
    char *text = host_read_file(path);
    if (!text) { fprintf(stderr, "fmu_runner: --inputs = %s: cannot read the file\n", path); return 2; }
    char *line = strtok(text, "\r\n");
    if (!line || strncmp(line, "time,", 5)) {
        fprintf(stderr, "fmu_runner: --inputs = %s: the header must start with time,\n", path); free(text); return 2;
    }
    for (char *c = line + 5, *next; c && *c; c = next) {
        next = strchr(c, ',');
        if (next) *next++ = 0;
        if (in->ncol == 64) { fprintf(stderr, "fmu_runner: --inputs = %s: more than 64 columns\n", path); free(text); return 2; }
        snprintf(in->names[in->ncol++], 256, "%s", c);
    }
    long cap = 0;
    while ((line = strtok(NULL, "\r\n"))) {
        if (in->nrow == cap) {
            cap = cap ? 2 * cap : 1024;
            double *nv = realloc(in->v, sizeof(double) * (size_t)cap * (size_t)(in->ncol + 1));
            if (!nv) { free(text); return 2; }
            in->v = nv;
        }
        char *c = line;
        for (int j = 0; j <= in->ncol; j++) {
            char *end;
            in->v[in->nrow * (in->ncol + 1) + j] = strtod(c, &end);
            if (end == c || (j < in->ncol ? *end != ',' : *end != 0)) {
                fprintf(stderr, "fmu_runner: --inputs = %s: row %ld is not %d numbers\n", path, in->nrow + 1, in->ncol + 1);
                free(text); return 2;
            }
            c = end + 1;
        }
        in->nrow++;
    }
    free(text);
    return 0;
}

int main(int argc, char **argv) {
    if (argc < 2) return usage();
    long steps = 100;
    double h = 0.01, t0 = 0.0;
    const char *sets[1024], *inputs_path = NULL, *platform = NULL;
    int nsets = 0;
    for (int i = 2; i < argc; i++) {
        char *end;
        if (!strcmp(argv[i], "-v")) verbose = 1;
        else if (!strcmp(argv[i], "--steps") && i + 1 < argc) {
            steps = strtol(argv[++i], &end, 10);
            if (*end || steps < 0) { fprintf(stderr, "fmu_runner: --steps = %s is out of range; allowed: an integer >= 0\n", argv[i]); return 2; }
        } else if (!strcmp(argv[i], "--step") && i + 1 < argc) {
            h = strtod(argv[++i], &end);
            if (*end || !(h > 0) || !isfinite(h)) { fprintf(stderr, "fmu_runner: --step = %s is out of range; allowed: > 0\n", argv[i]); return 2; }
        } else if (!strcmp(argv[i], "--start") && i + 1 < argc) {
            t0 = strtod(argv[++i], &end);
            if (*end || !isfinite(t0)) { fprintf(stderr, "fmu_runner: --start = %s is out of range; allowed: a finite number\n", argv[i]); return 2; }
        } else if (!strcmp(argv[i], "--inputs") && i + 1 < argc) inputs_path = argv[++i];
        else if (!strcmp(argv[i], "--platform") && i + 1 < argc) platform = argv[++i];
        else if (strchr(argv[i], '=') && nsets < 1024) sets[nsets++] = argv[i];
        else return usage();
    }
    HostFMU m;
    char err[1024];
    Inputs in;
    memset(&in, 0, sizeof in);
    if (inputs_path && read_inputs(inputs_path, &in)) { free(in.v); return 2; }
    if (host_load_from(&m, argv[1], platform, err, sizeof err)) { fprintf(stderr, "fmu_runner: %s\n", err); free(in.v); return 2; }
    const HostVar *in_vars[64];
    for (int j = 0; j < in.ncol; j++) {
        in_vars[j] = host_find(&m, in.names[j]);
        if (!in_vars[j] || in_vars[j]->type != 'R') {
            fprintf(stderr, "fmu_runner: --inputs column %s is not a Real variable of %s\n", in.names[j], m.id);
            free(in.v); host_unload(&m); return 2;
        }
    }
    if (inputs_path && in.nrow < steps) {
        fprintf(stderr, "fmu_runner: --inputs = %s has %ld rows; allowed: at least --steps = %ld\n", inputs_path, in.nrow, steps);
        free(in.v); host_unload(&m); return 2;
    }
    char res[PATH_MAX + 32];
    host_resources(&m, res, sizeof res);
    int outs[4096], nout = 0, rc = 0;
    for (int i = 0; i < m.n && nout < 4096; i++)
        if (!strcmp(m.vars[i].causality, "output") && (m.vars[i].type == 'R' || m.vars[i].type == 'I')) outs[nout++] = i;

    void *c = NULL;
    fmi2CallbackFunctions cb = {log2_cb, calloc, free, NULL, NULL};
    if (m.version == 2) {
        c = ((fmi2InstantiateTYPE *)host_sym(&m, "fmi2Instantiate"))("runner", fmi2CoSimulation, m.guid, res, &cb, fmi2False, verbose);
    } else {
        c = ((fmi3InstantiateCoSimulationTYPE *)host_sym(&m, "fmi3InstantiateCoSimulation"))(
            "runner", m.guid, res, fmi3False, verbose, fmi3False, fmi3False, NULL, 0, NULL, log3_cb, NULL);
    }
    if (!c) { fprintf(stderr, "fmu_runner: instantiation of %s failed\n", m.id); host_unload(&m); return 1; }

    for (int k = 0; k < nsets; k++) {
        char name[256];
        const char *eq = strchr(sets[k], '=');
        snprintf(name, sizeof name, "%.*s", (int)(eq - sets[k]), sets[k]);
        const HostVar *v = host_find(&m, name);
        if (!v) { fprintf(stderr, "fmu_runner: %s is not a variable of %s\n", name, m.id); rc = 2; goto done; }
        const char *val = eq + 1;
        char *end;
        if (v->type == 'R') {
            double x = strtod(val, &end);
            if (*end) { fprintf(stderr, "fmu_runner: %s = %s is out of range; allowed: a number\n", name, val); rc = 2; goto done; }
            if (m.version == 2) CALL(((fmi2SetRealTYPE *)host_sym(&m, "fmi2SetReal"))(c, &v->vr, 1, &x), sets[k]);
            else CALL(((fmi3SetFloat64TYPE *)host_sym(&m, "fmi3SetFloat64"))(c, &v->vr, 1, &x, 1), sets[k]);
        } else if (v->type == 'I') {
            long x = strtol(val, &end, 10);
            if (*end) { fprintf(stderr, "fmu_runner: %s = %s is out of range; allowed: an integer\n", name, val); rc = 2; goto done; }
            int xi = (int)x;
            if (m.version == 2) CALL(((fmi2SetIntegerTYPE *)host_sym(&m, "fmi2SetInteger"))(c, &v->vr, 1, &xi), sets[k]);
            else CALL(((fmi3SetInt32TYPE *)host_sym(&m, "fmi3SetInt32"))(c, &v->vr, 1, &xi, 1), sets[k]);
        } else if (v->type == 'B') {
            int b = !strcmp(val, "true") || !strcmp(val, "1");
            if (!b && strcmp(val, "false") && strcmp(val, "0")) {
                fprintf(stderr, "fmu_runner: %s = %s is out of range; allowed: true, false\n", name, val); rc = 2; goto done;
            }
            if (m.version == 2) { fmi2Boolean x = b; CALL(((fmi2SetBooleanTYPE *)host_sym(&m, "fmi2SetBoolean"))(c, &v->vr, 1, &x), sets[k]); }
            else { fmi3Boolean x = b; CALL(((fmi3SetBooleanTYPE *)host_sym(&m, "fmi3SetBoolean"))(c, &v->vr, 1, &x, 1), sets[k]); }
        } else { fprintf(stderr, "fmu_runner: %s has a type the runner cannot set\n", name); rc = 2; goto done; }
    }
    if (m.version == 2) {
        CALL(((fmi2SetupExperimentTYPE *)host_sym(&m, "fmi2SetupExperiment"))(c, fmi2False, 0.0, t0, fmi2False, 0.0), "fmi2SetupExperiment");
        CALL(((fmi2EnterInitializationModeTYPE *)host_sym(&m, "fmi2EnterInitializationMode"))(c), "fmi2EnterInitializationMode");
        CALL(((fmi2ExitInitializationModeTYPE *)host_sym(&m, "fmi2ExitInitializationMode"))(c), "fmi2ExitInitializationMode");
    } else {
        CALL(((fmi3EnterInitializationModeTYPE *)host_sym(&m, "fmi3EnterInitializationMode"))(c, fmi3False, 0.0, t0, fmi3False, 0.0), "fmi3EnterInitializationMode");
        CALL(((fmi3ExitInitializationModeTYPE *)host_sym(&m, "fmi3ExitInitializationMode"))(c), "fmi3ExitInitializationMode");
    }
    printf("time");
    for (int j = 0; j < nout; j++) printf(",%s", m.vars[outs[j]].name);
    printf("\n");
    for (long n = 0; n <= steps; n++) {
        const double t = t0 + (double)n * h;
        printf("%.17g", t);
        for (int j = 0; j < nout; j++) {
            const HostVar *v = &m.vars[outs[j]];
            if (v->type == 'R') {
                double x;
                if (m.version == 2) CALL(((fmi2GetRealTYPE *)host_sym(&m, "fmi2GetReal"))(c, &v->vr, 1, &x), "fmi2GetReal");
                else CALL(((fmi3GetFloat64TYPE *)host_sym(&m, "fmi3GetFloat64"))(c, &v->vr, 1, &x, 1), "fmi3GetFloat64");
                printf(",%.17g", x);
            } else {
                int x;
                if (m.version == 2) CALL(((fmi2GetIntegerTYPE *)host_sym(&m, "fmi2GetInteger"))(c, &v->vr, 1, &x), "fmi2GetInteger");
                else CALL(((fmi3GetInt32TYPE *)host_sym(&m, "fmi3GetInt32"))(c, &v->vr, 1, &x, 1), "fmi3GetInt32");
                printf(",%d", x);
            }
        }
        printf("\n");
        if (n == steps) break;
        if (in.ncol) {
            const double *row = in.v + n * (in.ncol + 1);
            if (fabs(row[0] - t) > 1e-9 * (1 + fabs(t))) {
                fprintf(stderr, "fmu_runner: --inputs row %ld has time %.17g; allowed: %.17g\n", n + 1, row[0], t);
                rc = 2; goto done;
            }
            for (int j = 0; j < in.ncol; j++) {
                if (m.version == 2) CALL(((fmi2SetRealTYPE *)host_sym(&m, "fmi2SetReal"))(c, &in_vars[j]->vr, 1, row + 1 + j), "fmi2SetReal");
                else CALL(((fmi3SetFloat64TYPE *)host_sym(&m, "fmi3SetFloat64"))(c, &in_vars[j]->vr, 1, row + 1 + j, 1), "fmi3SetFloat64");
            }
        }
        if (m.version == 2) {
            CALL(((fmi2DoStepTYPE *)host_sym(&m, "fmi2DoStep"))(c, t, h, fmi2True), "fmi2DoStep");
        } else {
            fmi3Boolean ev, term, early;
            fmi3Float64 last;
            CALL(((fmi3DoStepTYPE *)host_sym(&m, "fmi3DoStep"))(c, t, h, fmi3True, &ev, &term, &early, &last), "fmi3DoStep");
            if (term) break;
        }
    }
    if (m.version == 2) CALL(((fmi2TerminateTYPE *)host_sym(&m, "fmi2Terminate"))(c), "fmi2Terminate");
    else CALL(((fmi3TerminateTYPE *)host_sym(&m, "fmi3Terminate"))(c), "fmi3Terminate");
done:
    fflush(stdout);
    if (m.version == 2) ((fmi2FreeInstanceTYPE *)host_sym(&m, "fmi2FreeInstance"))(c);
    else ((fmi3FreeInstanceTYPE *)host_sym(&m, "fmi3FreeInstance"))(c);
    host_unload(&m);
    free(in.v);
    return rc;
}
