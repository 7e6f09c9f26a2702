/* (L) of bench/bench_closed_loop.py: the limit of the master's native loop. A plain C program
 * (libc, libdl, libm) that dlopens the native plant FMU and the native controller FMU (FMI 2,
 * both extracted) and runs the closed loop calling their FMI functions directly, with the
 * master's coupling and the master's calls (sim.engine.LoopEngine with FMUController): per step the
 * plant state check, the controller's set-real of its 12 inputs, doStep(t_n, h) and get-real of
 * all its outputs, then the plant's set-real of tau_R, tau_L, F_d, T_d, doStep(t_n, h) and
 * get-real of all its outputs. No disturbance, no sensor, no torque limit (the offset run).
 *
 *   loop_limit PLANT_DIR CTRL_DIR REF.bin N H REPEATS OUT.bin [plant|ctrl:NAME=VALUE ...]
 *
 * REF.bin: (N + 1) x 7 doubles, the reference x, y, phi, v, omega, dv, domega at t_n = n H (the
 * master's reference grid, written by the bench). The plant's x0, y0, phi0 are set like any
 * other parameter (plant:x0=...). Each repeat instantiates both FMUs, initialises them, runs
 * the N steps and frees them; stdout: "best_us_per_step=<the fastest repeat's loop time / N>";
 * OUT.bin: the last repeat's plant outputs (N + 1 rows) and torques (N rows).
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "fmi2Functions.h"

static void die(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "loop_limit: ");
    vfprintf(stderr, fmt, ap);
    fprintf(stderr, "\n");
    va_end(ap);
    exit(1);
}

typedef struct {
    void *lib;
    char *xml;
    char guid[128], id[128], uri[1200];
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2GetRealTYPE *get_real;
    fmi2DoStepTYPE *do_step;
} Fmu;

static char *read_file(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) die("cannot open %s", path);
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *b = malloc((size_t)n + 1);
    if (!b || fread(b, 1, (size_t)n, f) != (size_t)n) die("cannot read %s", path);
    b[n] = 0;
    fclose(f);
    return b;
}

static void attr(const char *xml, const char *key, char *out, size_t len) {
    char k[64];
    snprintf(k, sizeof k, "%s=\"", key);
    const char *p = strstr(xml, k);
    if (!p) die("no %s in modelDescription.xml", key);
    p += strlen(k);
    size_t i = 0;
    while (*p && *p != '"' && i + 1 < len) out[i++] = *p++;
    out[i] = 0;
}

/* value reference and type ('R' or 'I') of variable name */
static unsigned vr_of(const Fmu *f, const char *name, char *type) {
    char k[160];
    snprintf(k, sizeof k, " name=\"%s\"", name);
    const char *p = strstr(f->xml, k);
    if (!p) die("variable %s not in %s", name, f->id);
    const char *q = strstr(p, "valueReference=\"");
    const char *end = strstr(p, "</ScalarVariable>");
    if (!q || !end) die("variable %s: no valueReference", name);
    if (type) *type = strstr(p, "<Integer") && strstr(p, "<Integer") < end ? 'I' : 'R';
    return (unsigned)strtoul(q + 16, NULL, 10);
}

static void *sym(Fmu *f, const char *name) {
    void *s = dlsym(f->lib, name);
    if (!s) die("%s: no symbol %s", f->id, name);
    return s;
}

static void load(Fmu *f, const char *dir) {
    char path[1200];
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    f->xml = read_file(path);
    attr(f->xml, "guid", f->guid, sizeof f->guid);
    const char *cs = strstr(f->xml, "<CoSimulation");
    if (!cs) die("%s: no CoSimulation", dir);
    attr(cs, "modelIdentifier", f->id, sizeof f->id);
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, f->id);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) die("dlopen %s: %s", path, dlerror());
    snprintf(f->uri, sizeof f->uri, "file://%s/resources", dir);
    f->instantiate = (fmi2InstantiateTYPE *)sym(f, "fmi2Instantiate");
    f->free_instance = (fmi2FreeInstanceTYPE *)sym(f, "fmi2FreeInstance");
    f->setup = (fmi2SetupExperimentTYPE *)sym(f, "fmi2SetupExperiment");
    f->enter = (fmi2EnterInitializationModeTYPE *)sym(f, "fmi2EnterInitializationMode");
    f->exit_init = (fmi2ExitInitializationModeTYPE *)sym(f, "fmi2ExitInitializationMode");
    f->set_real = (fmi2SetRealTYPE *)sym(f, "fmi2SetReal");
    f->set_integer = (fmi2SetIntegerTYPE *)sym(f, "fmi2SetInteger");
    f->get_real = (fmi2GetRealTYPE *)sym(f, "fmi2GetReal");
    f->do_step = (fmi2DoStepTYPE *)sym(f, "fmi2DoStep");
}

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status st, fmi2String cat, fmi2String msg, ...) {
    (void)env; (void)cat;
    if (st > fmi2Warning) fprintf(stderr, "%s: %s\n", name, msg);
}

/* the names of all Real outputs of f in document order (the master's order), their vrs */
static int outputs(const Fmu *f, unsigned *vr, int max) {
    int n = 0;
    const char *p = f->xml;
    while ((p = strstr(p, "<ScalarVariable")) && n < max) {
        const char *end = strstr(p, "</ScalarVariable>");
        const char *c = strstr(p, "causality=\"output\"");
        if (c && c < end) {
            const char *q = strstr(p, "valueReference=\"");
            vr[n++] = (unsigned)strtoul(q + 16, NULL, 10);
        }
        p = end;
    }
    return n;
}

typedef struct { Fmu *f; char name[128]; double value; } Setting;

static fmi2Component start(Fmu *f, const char *inst_name, const Setting *s, int ns, double stop) {
    static const fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = f->instantiate(inst_name, fmi2CoSimulation, f->guid, f->uri, &cb, fmi2False, fmi2False);
    if (!c) die("%s: instantiate failed", f->id);
    if (f->setup(c, fmi2False, 0.0, 0.0, fmi2True, stop) > fmi2Warning) die("%s: setup", f->id);
    for (int i = 0; i < ns; i++) {
        if (s[i].f != f) continue;
        char type;
        const unsigned vr = vr_of(f, s[i].name, &type);
        fmi2Status st;
        if (type == 'I') { const fmi2Integer v = (fmi2Integer)s[i].value; st = f->set_integer(c, &vr, 1, &v); }
        else st = f->set_real(c, &vr, 1, &s[i].value);
        if (st > fmi2Warning) die("%s: set %s", f->id, s[i].name);
    }
    if (f->enter(c) > fmi2Warning || f->exit_init(c) > fmi2Warning) die("%s: initialisation failed", f->id);
    return c;
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc < 8) die("usage: loop_limit PLANT_DIR CTRL_DIR REF.bin N H REPEATS OUT.bin [plant|ctrl:NAME=VALUE ...]");
    Fmu plant = {0}, ctrl = {0};
    load(&plant, argv[1]);
    load(&ctrl, argv[2]);
    const int N = atoi(argv[4]);
    const double h = atof(argv[5]);
    const int repeats = atoi(argv[6]);
    if (N < 1 || !(h > 0) || repeats < 1) die("N, H, REPEATS must be positive");
    FILE *rf = fopen(argv[3], "rb");
    double *ref = malloc(sizeof(double) * 7 * (N + 1));
    if (!rf || !ref || fread(ref, sizeof(double), 7 * (size_t)(N + 1), rf) != 7 * (size_t)(N + 1)) die("cannot read %s", argv[3]);
    fclose(rf);
    Setting *set = calloc((size_t)argc, sizeof(Setting));
    int ns = 0;
    for (int i = 8; i < argc; i++) {
        char *eq = strchr(argv[i], '=');
        const int is_plant = !strncmp(argv[i], "plant:", 6), is_ctrl = !strncmp(argv[i], "ctrl:", 5);
        if (!eq || (!is_plant && !is_ctrl)) die("bad setting %s", argv[i]);
        set[ns].f = is_plant ? &plant : &ctrl;
        const char *name = argv[i] + (is_plant ? 6 : 5);
        snprintf(set[ns].name, sizeof set[ns].name, "%.*s", (int)(eq - name), name);
        set[ns].value = strtod(eq + 1, NULL);
        ns++;
    }
    unsigned p_out[64], c_out[64];
    const int npo = outputs(&plant, p_out, 64), nco = outputs(&ctrl, c_out, 64);
    const unsigned p_in[4] = {vr_of(&plant, "tau_R", NULL), vr_of(&plant, "tau_L", NULL),
                              vr_of(&plant, "F_d", NULL), vr_of(&plant, "T_d", NULL)};
    static const char *const CIN[12] = {"x", "y", "phi", "v", "omega", "x_r", "y_r", "phi_r", "v_r", "omega_r", "dv_r", "domega_r"};
    unsigned c_in[12];
    for (int i = 0; i < 12; i++) c_in[i] = vr_of(&ctrl, CIN[i], NULL);
    int ix[5];
    static const char *const STATE[5] = {"x", "y", "phi", "v", "omega"};
    for (int k = 0; k < 5; k++) {
        const unsigned vr = vr_of(&plant, STATE[k], NULL);
        ix[k] = -1;
        for (int i = 0; i < npo; i++) if (p_out[i] == vr) ix[k] = i;
        if (ix[k] < 0) die("plant output %s missing", STATE[k]);
    }
    double *Y = malloc(sizeof(double) * (size_t)npo * (N + 1)), *U = calloc(4 * (size_t)N, sizeof(double));
    double *C = malloc(sizeof(double) * (size_t)nco);
    double best = 1e300;
    for (int rep = 0; rep < repeats; rep++) {
        fmi2Component pc = start(&plant, "plant", set, ns, N * h);
        fmi2Component cc = start(&ctrl, "controller", set, ns, N * h);
        const double t0 = now();
        if (plant.get_real(pc, p_out, (size_t)npo, Y) > fmi2Warning) die("plant get");
        for (int n = 0; n < N; n++) {
            const double t = 0.0 + n * h;
            const double *y = Y + (size_t)npo * n;
            const double s = y[ix[0]] + y[ix[1]] + y[ix[2]] + y[ix[3]] + y[ix[4]];
            if (!(-1e12 < s && s < 1e12)) die("diverged at t = %g", t);
            double u[12];
            for (int k = 0; k < 5; k++) u[k] = y[ix[k]];
            memcpy(u + 5, ref + 7 * n, 7 * sizeof(double));
            if (ctrl.set_real(cc, c_in, 12, u) > fmi2Warning || ctrl.do_step(cc, t, h, fmi2True) > fmi2Warning ||
                ctrl.get_real(cc, c_out, (size_t)nco, C) > fmi2Warning) die("controller failed at t = %g", t);
            double *in = U + 4 * n;
            in[0] = C[0]; in[1] = C[1];
            if (!(-1e12 < in[0] + in[1] && in[0] + in[1] < 1e12)) die("non-finite torque at t = %g", t);
            if (plant.set_real(pc, p_in, 4, in) > fmi2Warning || plant.do_step(pc, t, h, fmi2True) > fmi2Warning ||
                plant.get_real(pc, p_out, (size_t)npo, Y + (size_t)npo * (n + 1)) > fmi2Warning)
                die("plant failed at t = %g", t);
        }
        const double dt = now() - t0;
        if (dt < best) best = dt;
        plant.free_instance(pc);
        ctrl.free_instance(cc);
    }
    FILE *of = fopen(argv[7], "wb");
    if (!of || fwrite(Y, sizeof(double), (size_t)npo * (N + 1), of) != (size_t)npo * (N + 1) ||
        fwrite(U, sizeof(double), 4 * (size_t)N, of) != 4 * (size_t)N) die("cannot write %s", argv[7]);
    fclose(of);
    printf("outputs=%d best_us_per_step=%.4f\n", npo, 1e6 * best / N);
    free(Y); free(U); free(C); free(ref); free(set);
    free(plant.xml); free(ctrl.xml);
    dlclose(plant.lib); dlclose(ctrl.lib);
    return 0;
}
