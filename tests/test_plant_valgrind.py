"""Memory: a small C host dlopen()s the FMI 2 and FMI 3 binaries, makes several instances of
FMI 2 CS, FMI 2 ME, FMI 3 CS and FMI 3 ME, steps them, gets/sets/serialises FMU states, goes
through the error paths (bad parameter, NaN input, calls out of order, unknown value
reference, wrong GUID, a garbage serialised state), resets and frees everything; under
valgrind --leak-check=full no error and no definite leak may show."""

import shutil
import subprocess
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.exhaustive,
              pytest.mark.skipif(shutil.which("valgrind") is None,
                                 reason="valgrind is not on PATH (Debian: apt-get install valgrind)")]

HOST = r"""
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

static int n_error_logs = 0, failures = 0;
#define CHECK(cond) do { if (!(cond)) { fprintf(stderr, "CHECK failed line %d: %s\n", __LINE__, #cond); failures++; } } while (0)

static void *sym(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) { fprintf(stderr, "missing %s\n", name); exit(2); }
    return f;
}

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status st, fmi2String cat, fmi2String fmt, ...) {
    (void)env; (void)name; (void)cat;
    char buf[1024]; va_list ap; va_start(ap, fmt); vsnprintf(buf, sizeof buf, fmt, ap); va_end(ap);
    if (st >= fmi2Error) n_error_logs++;
}
static void logger3(fmi3InstanceEnvironment env, fmi3Status st, fmi3String cat, fmi3String msg) {
    (void)env; (void)cat; (void)msg;
    if (st >= fmi3Error) n_error_logs++;
}

/* value references passed on the command line */
static unsigned VR_tau_R, VR_tau_L, VR_r, VR_x, VR_der_v;

#define F2(name) fmi2##name##TYPE *name = (fmi2##name##TYPE *)sym(lib, "fmi2" #name)
static void fmi2_session(const char *path, const char *guid) {
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); exit(2); }
    F2(Instantiate); F2(FreeInstance); F2(SetupExperiment); F2(EnterInitializationMode);
    F2(ExitInitializationMode); F2(Terminate); F2(Reset); F2(GetReal); F2(SetReal); F2(DoStep);
    F2(GetFMUstate); F2(SetFMUstate); F2(FreeFMUstate); F2(SerializedFMUstateSize);
    F2(SerializeFMUstate); F2(DeSerializeFMUstate); F2(GetDirectionalDerivative);
    F2(EnterContinuousTimeMode); F2(NewDiscreteStates); F2(SetContinuousStates); F2(GetDerivatives);
    fmi2CallbackFunctions cb = {logger2, calloc, free, NULL, NULL};
    const double h = 0.01;

    CHECK(Instantiate("bad", fmi2CoSimulation, "{not-the-guid}", "", &cb, 0, 0) == NULL);

    for (int kind = 0; kind < 2; kind++) {
        fmi2Component c[3];
        for (int i = 0; i < 3; i++) {
            c[i] = Instantiate("p", kind ? fmi2CoSimulation : fmi2ModelExchange, guid, "", &cb, 0, 0);
            CHECK(c[i] != NULL);
            CHECK(SetupExperiment(c[i], 0, 0.0, 0.0, 0, 0.0) == fmi2OK);
            CHECK(EnterInitializationMode(c[i]) == fmi2OK);
            CHECK(ExitInitializationMode(c[i]) == fmi2OK);
        }
        double u[2] = {0.03, -0.01}, x;
        unsigned in[2] = {VR_tau_R, VR_tau_L};
        if (kind) {  /* co-simulation */
            for (int k = 0; k < 50; k++)
                for (int i = 0; i < 3; i++) { CHECK(SetReal(c[i], in, 2, u) == fmi2OK); CHECK(DoStep(c[i], k * h, h, 1) == fmi2OK); }
            fmi2FMUstate s = NULL, s2 = NULL;
            CHECK(GetFMUstate(c[0], &s) == fmi2OK);
            CHECK(GetFMUstate(c[0], &s) == fmi2OK);  /* reuse */
            size_t n = 0;
            CHECK(SerializedFMUstateSize(c[0], s, &n) == fmi2OK);
            char *buf = malloc(n);
            CHECK(SerializeFMUstate(c[0], s, buf, n) == fmi2OK);
            CHECK(DeSerializeFMUstate(c[1], buf, n, &s2) == fmi2OK);
            CHECK(SetFMUstate(c[1], s2) == fmi2OK);
            buf[0] ^= 1;
            fmi2FMUstate s3 = NULL;
            CHECK(DeSerializeFMUstate(c[1], buf, n, &s3) == fmi2Error);  /* garbage */
            CHECK(s3 == NULL);
            free(buf);
            CHECK(FreeFMUstate(c[0], &s) == fmi2OK);
            CHECK(FreeFMUstate(c[1], &s2) == fmi2OK);
            double nan = NAN;
            CHECK(SetReal(c[2], in, 1, &nan) == fmi2OK);
            CHECK(DoStep(c[2], 50 * h, h, 1) == fmi2Error);             /* NaN input */
            CHECK(Reset(c[2]) == fmi2OK);
            CHECK(DoStep(c[2], 0.0, h, 1) == fmi2Error);                /* before initialisation */
        } else {     /* model exchange */
            fmi2EventInfo info;
            double xs[9] = {0.1, 0.2, 0.3, 0.4, 0.5, 0, 0, 0, 0}, dx[9], dd;
            unsigned kn = VR_x, unk = VR_der_v;
            double seed = 1.0;
            for (int i = 0; i < 3; i++) {
                CHECK(NewDiscreteStates(c[i], &info) == fmi2OK);
                CHECK(EnterContinuousTimeMode(c[i]) == fmi2OK);
                CHECK(SetContinuousStates(c[i], xs, 9) == fmi2OK);
                CHECK(SetReal(c[i], in, 2, u) == fmi2OK);
                CHECK(GetDerivatives(c[i], dx, 9) == fmi2OK);
                CHECK(GetDirectionalDerivative(c[i], &unk, 1, &kn, 1, &seed, &dd) == fmi2OK);
            }
            fmi2FMUstate s = NULL;
            CHECK(GetFMUstate(c[0], &s) == fmi2OK);
            CHECK(SetFMUstate(c[0], s) == fmi2OK);
            CHECK(FreeFMUstate(c[0], &s) == fmi2OK);
            CHECK(GetDerivatives(c[0], dx, 8) == fmi2Error);          /* wrong nx */
        }
        unsigned bad = 999999;
        CHECK(GetReal(c[0], &bad, 1, &x) == fmi2Error);                /* unknown vr */
        CHECK(Terminate(c[0]) == fmi2OK);
        for (int i = 0; i < 3; i++) FreeInstance(c[i]);
    }
    /* bad parameter */
    fmi2Component b = Instantiate("b", fmi2CoSimulation, guid, "", &cb, 0, 1);
    double r = -1.0;
    CHECK(SetReal(b, &VR_r, 1, &r) == fmi2OK);
    CHECK(EnterInitializationMode(b) == fmi2OK);
    CHECK(ExitInitializationMode(b) == fmi2Error);
    CHECK(DoStep(b, 0.0, 0.01, 1) == fmi2Error);
    FreeInstance(b);
    dlclose(lib);
}

#define F3(name) fmi3##name##TYPE *name = (fmi3##name##TYPE *)sym(lib, "fmi3" #name)
static void fmi3_session(const char *path, const char *token) {
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); exit(2); }
    F3(InstantiateCoSimulation); F3(InstantiateModelExchange); F3(FreeInstance); F3(EnterInitializationMode);
    F3(ExitInitializationMode); F3(Terminate); F3(Reset); F3(GetFloat64); F3(SetFloat64); F3(DoStep);
    F3(GetFMUState); F3(SetFMUState); F3(FreeFMUState); F3(SerializedFMUStateSize); F3(SerializeFMUState);
    F3(DeserializeFMUState); F3(EnterContinuousTimeMode); F3(SetContinuousStates);
    F3(GetContinuousStateDerivatives); F3(GetDirectionalDerivative);
    const double h = 0.01;
    fmi3Boolean ev, term, early; fmi3Float64 last;
    unsigned in[2] = {VR_tau_R, VR_tau_L};
    double u[2] = {0.03, -0.01}, x;

    CHECK(InstantiateCoSimulation("bad", "{nope}", "", 0, 0, 0, 0, NULL, 0, NULL, logger3, NULL) == NULL);
    CHECK(InstantiateCoSimulation("ev", token, "", 0, 0, 1, 0, NULL, 0, NULL, logger3, NULL) == NULL);

    fmi3Instance c[3];
    for (int i = 0; i < 3; i++) {
        c[i] = InstantiateCoSimulation("p", token, "", 0, 0, 0, 0, NULL, 0, NULL, logger3, NULL);
        CHECK(c[i] != NULL);
        CHECK(EnterInitializationMode(c[i], 0, 0.0, 0.0, 0, 0.0) == fmi3OK);
        CHECK(ExitInitializationMode(c[i]) == fmi3OK);
    }
    for (int k = 0; k < 50; k++)
        for (int i = 0; i < 3; i++) {
            CHECK(SetFloat64(c[i], in, 2, u, 2) == fmi3OK);
            CHECK(DoStep(c[i], k * h, h, 1, &ev, &term, &early, &last) == fmi3OK);
        }
    fmi3FMUState s = NULL, s2 = NULL;
    CHECK(GetFMUState(c[0], &s) == fmi3OK);
    CHECK(GetFMUState(c[0], &s) == fmi3OK);
    size_t n = 0;
    CHECK(SerializedFMUStateSize(c[0], s, &n) == fmi3OK);
    fmi3Byte *buf = malloc(n);
    CHECK(SerializeFMUState(c[0], s, buf, n) == fmi3OK);
    CHECK(DeserializeFMUState(c[1], buf, n, &s2) == fmi3OK);
    CHECK(SetFMUState(c[1], s2) == fmi3OK);
    CHECK(DeserializeFMUState(c[1], buf, n - 1, &s2) == fmi3Error);   /* truncated */
    free(buf);
    CHECK(FreeFMUState(c[0], &s) == fmi3OK);
    CHECK(FreeFMUState(c[1], &s2) == fmi3OK);
    double inf = INFINITY;
    CHECK(SetFloat64(c[2], in, 1, &inf, 1) == fmi3OK);
    CHECK(DoStep(c[2], 50 * h, h, 1, &ev, &term, &early, &last) == fmi3Error);  /* inf input */
    CHECK(Reset(c[2]) == fmi3OK);
    unsigned bad = 999999;
    CHECK(GetFloat64(c[0], &bad, 1, &x, 1) == fmi3Error);
    CHECK(Terminate(c[0]) == fmi3OK);
    for (int i = 0; i < 3; i++) FreeInstance(c[i]);

    fmi3Instance m = InstantiateModelExchange("me", token, "", 0, 0, NULL, logger3);
    CHECK(m != NULL);
    CHECK(EnterInitializationMode(m, 0, 0.0, 0.0, 0, 0.0) == fmi3OK);
    CHECK(ExitInitializationMode(m) == fmi3OK);
    CHECK(EnterContinuousTimeMode(m) == fmi3OK);
    double xs[9] = {0.1, 0.2, 0.3, 0.4, 0.5, 0, 0, 0, 0}, dx[9], seed = 1.0, dd;
    unsigned kn = VR_x, unk = VR_der_v;
    CHECK(SetContinuousStates(m, xs, 9) == fmi3OK);
    CHECK(GetContinuousStateDerivatives(m, dx, 9) == fmi3OK);
    CHECK(GetDirectionalDerivative(m, &unk, 1, &kn, 1, &seed, 1, &dd, 1) == fmi3OK);
    FreeInstance(m);

    fmi3Instance b = InstantiateCoSimulation("b", token, "", 0, 1, 0, 0, NULL, 0, NULL, logger3, NULL);
    double r = 0.0;
    CHECK(SetFloat64(b, &VR_r, 1, &r, 1) == fmi3OK);
    CHECK(EnterInitializationMode(b, 0, 0.0, 0.0, 0, 0.0) == fmi3OK);
    CHECK(ExitInitializationMode(b) == fmi3Error);
    FreeInstance(b);
    dlclose(lib);
}

int main(int argc, char **argv) {
    if (argc != 10) { fprintf(stderr, "usage: host so2 guid2 so3 token3 vr_tau_R vr_tau_L vr_r vr_x vr_der_v\n"); return 2; }
    VR_tau_R = atoi(argv[5]); VR_tau_L = atoi(argv[6]); VR_r = atoi(argv[7]); VR_x = atoi(argv[8]); VR_der_v = atoi(argv[9]);
    for (int round = 0; round < 2; round++) {  /* twice: dlopen/dlclose cycles leave nothing */
        fmi2_session(argv[1], argv[2]);
        fmi3_session(argv[3], argv[4]);
    }
    printf("failures=%d error_logs=%d\n", failures, n_error_logs);
    return failures ? 1 : 0;
}
"""

# error paths per round whose log the host counts (each logs exactly one error message)
# FMI 2: wrong GUID, CS: garbage state, NaN input, doStep before init, unknown vr;
#        ME: wrong nx, unknown vr; bad parameter, doStep in Error state           = 9
# FMI 3: wrong token, event mode, truncated state, inf input, unknown vr, bad parameter = 6
ERROR_LOGS_PER_ROUND = 15


@pytest.mark.slow
def test_plant_under_valgrind(plant_fmu_paths, tmp_path):
    import fmpy
    from fmpy import extract, read_model_description
    libs, guids = {}, {}
    for v, path in plant_fmu_paths.items():
        d = Path(extract(str(path), unzipdir=str(tmp_path / f"fmi{v}")))
        md = read_model_description(str(d))
        plat = fmpy.platform if v == 2 else fmpy.platform_tuple
        libs[v] = d / "binaries" / plat / f"NWMRPlant{fmpy.sharedLibraryExtension}"
        guids[v] = md.guid
        vr = {x.name: x.valueReference for x in md.modelVariables}
    (tmp_path / "host.c").write_text(HOST)
    exe = tmp_path / "host"
    cc = subprocess.run(["gcc", "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-g", "-O0", "-Wall", "-Werror",
                         f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(exe), str(tmp_path / "host.c"),
                         "-ldl", "-lm"], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    args = [str(libs[2]), guids[2], str(libs[3]), guids[3]] + \
        [str(vr[n]) for n in ("tau_R", "tau_L", "r", "x", "der_v")]
    plain = subprocess.run([str(exe)] + args, capture_output=True, text=True, timeout=60)
    assert plain.returncode == 0, plain.stdout + plain.stderr
    assert f"failures=0 error_logs={2 * ERROR_LOGS_PER_ROUND}" in plain.stdout, plain.stdout + plain.stderr
    res = subprocess.run(["valgrind", "--leak-check=full", "--show-leak-kinds=definite,indirect",
                          "--errors-for-leak-kinds=definite,indirect", "--error-exitcode=99", str(exe)] + args,
                         capture_output=True, text=True, timeout=120)
    report = res.stderr
    assert res.returncode == 0, res.stdout + report
    assert "ERROR SUMMARY: 0 errors" in report, report
    assert "definitely lost: 0 bytes" in report or "no leaks are possible" in report, report
    assert "indirectly lost: 0 bytes" in report or "no leaks are possible" in report, report
