/* LD_PRELOAD shim for x86_64 glibc: logs every call an FMU makes to the libm functions its
 * binaries import (sin, cos, sincos, atan, tanh, exp, expm1, pow, nearbyint, floor, log) and
 * returns glibc's own result, so the run is unchanged (tests/test_platform_runs.py checks it).
 * Records go to the file $NWMR_LIBM_LOG: int64 function (index in NAMES below), double a, b
 * (b: pow's exponent, else 0), double r1, r2 (r2: sincos's cosine, else 0).
 * The real functions are glibc's oldest version node, the one the shipped binaries bind to. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

/* sin cos atan exp expm1 tanh nearbyint floor log pow sincos: 0 .. 10 */
static FILE *out;

static void *real(const char *name) {
    static void *libm;
    void *f;
    if (!libm) libm = dlopen("libm.so.6", RTLD_NOW);
    f = libm ? dlvsym(libm, name, "GLIBC_2.2.5") : NULL;
    if (!f) { fprintf(stderr, "libm_log: no %s@GLIBC_2.2.5 in libm.so.6\n", name); abort(); }
    return f;
}

static void record(int64_t fn, double a, double b, double r1, double r2) {
    struct { int64_t fn; double a, b, r1, r2; } rec;
    if (!out) {
        const char *path = getenv("NWMR_LIBM_LOG");
        if (!path || !(out = fopen(path, "wb"))) { fprintf(stderr, "libm_log: cannot write $NWMR_LIBM_LOG\n"); abort(); }
    }
    rec.fn = fn; rec.a = a; rec.b = b; rec.r1 = r1; rec.r2 = r2;
    fwrite(&rec, sizeof rec, 1, out);
}

#define ONE(idx, name) double name(double a) { \
    static double (*f)(double); double r; \
    if (!f) *(void **)&f = real(#name); \
    r = f(a); record(idx, a, 0, r, 0); return r; }
ONE(0, sin) ONE(1, cos) ONE(2, atan) ONE(3, exp) ONE(4, expm1) ONE(5, tanh) ONE(6, nearbyint) ONE(7, floor) ONE(8, log)

double pow(double a, double b) {
    static double (*f)(double, double);
    double r;
    if (!f) *(void **)&f = real("pow");
    r = f(a, b); record(9, a, b, r, 0); return r;
}

void sincos(double a, double *s, double *c) {
    static void (*f)(double, double *, double *);
    if (!f) *(void **)&f = real("sincos");
    f(a, s, c); record(10, a, 0, *s, *c);
}

__attribute__((destructor)) static void done(void) { if (out) fclose(out); }
