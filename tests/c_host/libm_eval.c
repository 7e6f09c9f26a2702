/* Evaluates libm functions on given arguments with this platform's C library, called as an FMU
 * binary built for it calls them (x86_64-w64-mingw32-gcc: sin, cos, sincos, exp, expm1, pow,
 * nearbyint, floor, log from mingw-w64's libmingwex, atan and tanh from msvcrt.dll).
 *     libm_eval IN OUT
 * IN: records int64 function (the index of tests/c_host/libm_log.c), double a, double b;
 * OUT: double r1, double r2 per record. Exit 2 on a usage or file error. */
#define _GNU_SOURCE
#include <math.h>
#include <stdint.h>
#include <stdio.h>

/* through volatile pointers: the library's code, never a value the compiler folds */
static double (*volatile one[])(double) = {sin, cos, atan, exp, expm1, tanh, nearbyint, floor, log};
static double (*volatile two)(double, double) = pow;
static void (*volatile both)(double, double *, double *) = sincos;

int main(int argc, char **argv) {
    FILE *in, *out;
    struct { int64_t fn; double a, b; } rec;
    if (argc != 3 || !(in = fopen(argv[1], "rb")) || !(out = fopen(argv[2], "wb"))) {
        fprintf(stderr, "usage: libm_eval IN OUT (readable IN, writable OUT)\n");
        return 2;
    }
    while (fread(&rec, sizeof rec, 1, in) == 1) {
        double r[2] = {0, 0};
        if (rec.fn >= 0 && rec.fn < 9) r[0] = one[rec.fn](rec.a);
        else if (rec.fn == 9) r[0] = two(rec.a, rec.b);
        else if (rec.fn == 10) both(rec.a, &r[0], &r[1]);
        else { fprintf(stderr, "libm_eval: function %lld is not one of 0..10\n", (long long)rec.fn); return 2; }
        fwrite(r, sizeof r, 1, out);
    }
    return fclose(out) != 0 ? 2 : 0;
}
