"""C hot paths of the loop: one ctypes call per FMU sample instead of three; and the flat
metrics of one run (``nwmr_run_metrics``, for ``sim.scoring``: numpy's summation order, so the
values are numpy's bit for bit, tests/test_scoring.py).

A ctypes call costs about 0.45 us here (argument conversion, the GIL release), as much as the
native AFNTSMDC sample itself and a fifth of the plant's RK4 step. One FMU sample is three
calls (set the inputs, doStep, get the outputs), so both hot paths go through one C function
that makes the three calls and takes a context struct (the FMU's function pointers, the
instance, the buffers) as its only argument:

* ``nwmr_plant_step(plant_ctx *)``: the plant's step n of ``loop.LoopEngine``: inputs from row
  n of the recorder U, doStep(t_n, h_n), outputs into row n + 1 of Y; n advances by one.
* ``nwmr_ctrl_step(ctrl_ctx *)``: one sample of ``fmi.controller.FMUController``: t and the 12
  inputs from its buffer, doStep(t, period), outputs into its buffer (and, while recording,
  copied into the next row of the recording array).

Both return 0, or 4 * status + call for the first call that returned more than Warning
(call 1 set, 2 doStep, 3 get; the status as the FMU returned it, any int, capped at 2**28 so
the code cannot overflow or pass for another call), or a code with call bits 0: 64, the FMU
asked to terminate; 128, the controller context was disarmed, its instance closed or reset,
so no FMU function is called. The C is compiled once with gcc into the cache directory
(``$NWMR_COSIM_CACHE/native/nwmr_step-<hash>-<machine>.so``, written to a temporary file and
renamed, so concurrent builders never load a partial library). Without a C compiler
``functions()`` is None and the callers make the three ctypes calls from Python (same
values, slower).

Examples
--------
>>> from nwmr_cosim.fmi.trampoline import call_name
>>> call_name(4 * 3 + 2, 2)           # what failed, and with which status
('fmi2DoStep', 3)
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import subprocess
import tempfile
import threading

from .plant import cache_dir

__all__ = ["functions", "loop_function", "metrics_function", "settling_function", "address", "LoopCtx", "PlantCtx", "CtrlCtx", "call_name", "code", "TERMINATE", "CLOSED"]

TERMINATE = 64
CLOSED = 128     # nwmr_ctrl_step on a context whose comp is NULL (FMUController disarms it)

_C = r"""
#include <stddef.h>
#include <stdbool.h>
#include <string.h>
typedef int (*set2_t)(void *, const unsigned *, size_t, const double *);
typedef int (*get2_t)(void *, const unsigned *, size_t, double *);
typedef int (*step2_t)(void *, double, double, int);
typedef int (*set3_t)(void *, const unsigned *, size_t, const double *, size_t);
typedef int (*get3_t)(void *, const unsigned *, size_t, double *, size_t);
typedef int (*step3_t)(void *, double, double, bool, bool *, bool *, bool *, double *);

/* 4 * status + call: exact for any status an FMU returns (call bits 0: 64, 128 are ours) */
static int code(int call, int st) { return 4 * (st < (1 << 28) ? st : (1 << 28)) + call; }

/* set in[0..ni), doStep(t, h), get out[0..no): 0, or code(call, status > Warning) */
static int sample(void *set, void *step, void *get, void *comp, long v3,
                  const unsigned *in_vr, size_t ni, const double *in,
                  const unsigned *out_vr, size_t no, double *out, double t, double h,
                  bool *f0, bool *f1, bool *f2, double *f3) {
    int st;
    if (v3) {
        if ((st = ((set3_t)set)(comp, in_vr, ni, in, ni)) > 1) return code(1, st);
        if ((st = ((step3_t)step)(comp, t, h, true, f0, f1, f2, f3)) > 1) return code(2, st);
        if (*f1) return 64;                       /* terminateSimulation */
        if ((st = ((get3_t)get)(comp, out_vr, no, out, no)) > 1) return code(3, st);
    } else {
        if ((st = ((set2_t)set)(comp, in_vr, ni, in)) > 1) return code(1, st);
        if ((st = ((step2_t)step)(comp, t, h, 1)) > 1) return code(2, st);
        if ((st = ((get2_t)get)(comp, out_vr, no, out)) > 1) return code(3, st);
    }
    return 0;
}

typedef struct {
    void *set, *step, *get, *comp;
    const unsigned *in_vr, *out_vr;
    const double *u, *times, *steps;      /* U (rows of u_stride), t_n, h_n */
    double *y;                            /* Y (rows of y_stride) */
    size_t ni, no, u_stride, y_stride;
    long n, v3;
    bool f0, f1, f2;
    double f3;
} plant_ctx;

/* the plant's step n: U row n in, doStep(t_n, h_n), Y row n + 1 out; n advances */
__attribute__((visibility("default")))
int nwmr_plant_step(plant_ctx *c) {
    const long n = c->n++;
    return sample(c->set, c->step, c->get, c->comp, c->v3, c->in_vr, c->ni,
                  c->u + n * c->u_stride, c->out_vr, c->no, c->y + (n + 1) * c->y_stride,
                  c->times[n], c->steps[n], &c->f0, &c->f1, &c->f2, &c->f3);
}

typedef struct {
    void *set, *step, *get, *comp;
    const unsigned *in_vr, *out_vr;
    double *in, *out;                     /* in[0] = t, then the ni inputs */
    size_t ni, no;
    double h;
    long v3;
    bool f0, f1, f2;
    double f3;
    double *rec;                          /* while rec_left > 0: the outputs are copied here */
    size_t rec_left;
} ctrl_ctx;

/* one controller sample; a context whose instance was closed or reset has comp = NULL */
__attribute__((visibility("default")))
int nwmr_ctrl_step(ctrl_ctx *c) {
    if (!c->comp) return 128;
    int st = sample(c->set, c->step, c->get, c->comp, c->v3, c->in_vr, c->ni, c->in + 1,
                    c->out_vr, c->no, c->out, c->in[0], c->h, &c->f0, &c->f1, &c->f2, &c->f3);
    if (st) return st;
    if (c->rec_left) {
        memcpy(c->rec, c->out, c->no * sizeof(double));
        c->rec += c->no;
        c->rec_left--;
    }
    return 0;
}

/* ---- the master's whole loop in C (sim.engine: a controller FMU with its ctrl_ctx, the
 * Gauss-Seidel coupling, no sensor stage): per step the plant state check, the controller's
 * sample (t, the state, the reference row), the torque check and limit, the plant's step; the
 * same operations, in the same order, as the engine's Python loop ---- */
typedef struct {
    plant_ctx *p;
    ctrl_ctx *c;
    const double *ref;                    /* rows of 7: x, y, phi, v, omega, dv, domega at t_n */
    double *T;                            /* t_n */
    long N, ix, iy, ip, iv, iw;
    double lim;
    long n;                               /* out: the step where the run ended (N: none did) */
    long code;                            /* out: the failed call's code */
} loop_ctx;

/* 0: N steps done; 1: diverged or non-finite plant state at step n; 2: non-finite torque at n;
 * 3: the controller's sample n failed (code: nwmr_ctrl_step's); 4: the plant's step n (code:
 * nwmr_plant_step's) */
__attribute__((visibility("default")))
int nwmr_loop_run(loop_ctx *L) {
    plant_ctx *p = L->p;
    ctrl_ctx *c = L->c;
    for (long n = 0; n < L->N; n++) {
        const double t = p->times[n];
        const double *y = p->y + n * p->y_stride;
        const double x = y[L->ix], yy = y[L->iy], ph = y[L->ip], v = y[L->iv], w = y[L->iw];
        const double s = x + yy + ph + v + w;
        L->n = n;
        if (!(-1e12 < s && s < 1e12)) return 1;
        L->T[n] = t;
        double *in = c->in;
        in[0] = t; in[1] = x; in[2] = yy; in[3] = ph; in[4] = v; in[5] = w;
        memcpy(in + 6, L->ref + 7 * n, 7 * sizeof(double));
        int st = nwmr_ctrl_step(c);
        if (st) { L->code = st; return 3; }
        double tR = c->out[0], tL = c->out[1];
        if (!(-1e12 < tR + tL && tR + tL < 1e12)) return 2;
        const double lim = L->lim;
        if (lim > 0.0) {
            tR = tR > lim ? lim : (tR < -lim ? -lim : tR);
            tL = tL > lim ? lim : (tL < -lim ? -lim : tL);
        }
        double *u = (double *)p->u + n * p->u_stride;
        u[0] = tR; u[1] = tL;
        p->n = n;
        st = nwmr_plant_step(p);
        if (st) { L->code = st; return 4; }
    }
    L->n = L->N;
    return 0;
}

/* ---- the metrics of one run (sim.scoring.run_metrics), numpy's arithmetic bit for bit ---- */
#include <math.h>
#include <stdlib.h>

/* numpy's pairwise summation of a contiguous float64 array (add.reduce: identity 0, blocks
 * of 128 with 8 accumulators, halves rounded to a multiple of 8) of the terms f(v) over
 * v[idx[0..n)] (or v[0..n) without idx): 0 the value, 1 its square, 2 |v[i+1] - v[i]| (the
 * differences of the selected values, n of them from n + 1 selected). As numpy, the terms
 * are first written into a contiguous buffer (numpy's e[m], e * e, np.diff), then summed. */
static double pairwise(const double *a, long n) {
    if (n < 8) {
        double r = 0.0;
        for (long i = 0; i < n; i++) r += a[i];
        return r;
    }
    if (n <= 128) {
        double r[8];
        long i;
        for (int j = 0; j < 8; j++) r[j] = a[j];
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++) r[j] += a[i + j];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++) res += a[i];
        return res;
    }
    long n2 = n / 2;
    n2 -= n2 % 8;
    return pairwise(a, n2) + pairwise(a + n2, n - n2);
}

/* 0.0 + the sum, as add.reduce starts from its identity; a: n doubles of scratch */
static double np_sum(const double *v, const long *idx, long n, int f, double *a) {
    if (f == 2) {
        if (idx) for (long i = 0; i < n; i++) a[i] = fabs(v[idx[i + 1]] - v[idx[i]]);
        else for (long i = 0; i < n; i++) a[i] = fabs(v[i + 1] - v[i]);
    } else if (f == 1) {
        if (idx) for (long i = 0; i < n; i++) { const double x = v[idx[i]]; a[i] = x * x; }
        else for (long i = 0; i < n; i++) a[i] = v[i] * v[i];
    } else {
        if (idx) for (long i = 0; i < n; i++) a[i] = v[idx[i]];
        else for (long i = 0; i < n; i++) a[i] = v[i];
    }
    return 0.0 + pairwise(a, n);
}

/* metrics.rms / max_abs / total_variation over v[idx[0..n)]; NaN for None (an empty selection) */
static double sel_rms(const double *v, const long *idx, long n, double *a) {
    return n ? sqrt(np_sum(v, idx, n, 1, a) / (double)n) : NAN;
}
static double sel_max(const double *v, const long *idx, long n) {
    if (!n) return NAN;
    double m = fabs(v[idx[0]]);
    for (long i = 1; i < n; i++) {
        const double a = fabs(v[idx[i]]);
        if (isnan(a)) return a;               /* np.max propagates NaN */
        if (a > m) m = a;
    }
    return m;
}
static double sel_tv(const double *v, const long *idx, long n, double *a) {
    return n > 1 ? np_sum(v, idx, n - 1, 2, a) : 0.0;
}

/* the indices of t within [lo - 1e-9, hi + 1e-9] (metrics.window_mask), their number */
static long select_window(const double *t, long n, double lo, double hi, long *idx) {
    long k = 0;
    const double a = lo - 1e-9, b = hi + 1e-9;
    for (long i = 0; i < n; i++) if (t[i] >= a && t[i] <= b) idx[k++] = i;
    return k;
}

/* metrics.settling_time over the selected samples idx[0..k) from t_ref on */
static double settling(const double *t, const double *e, const long *idx, long k, double band, double t_ref) {
    const double from = t_ref - 1e-9;
    long first = -1, last_out = -1, last = -1;
    for (long j = 0; j < k; j++) {
        const long i = idx[j];
        if (!(t[i] >= from)) continue;
        if (first < 0) first = j;
        last = j;
        if (!(fabs(e[i]) <= band)) last_out = j;
    }
    if (first < 0 || last_out == last) return NAN;
    long kk = last_out < 0 ? first : last_out + 1;
    while (!(t[idx[kk]] >= from)) kk++;       /* the next considered sample */
    const double s = t[idx[kk]] - t_ref;
    return s > 0.0 ? s : 0.0;
}

/* out[0..9): x_e, y_e, phi_e x (rms over the window, max, settling time); out[9..15): tau_R,
 * tau_L x (rms, peak, total variation) over the window; out[15..18): the RMS over the RMS
 * window w[2..4). w = (t0, t1, rms t0, rms t1, t_ref, band x_e, y_e, phi_e); idx: n longs of
 * scratch. NaN stands for None. */
__attribute__((visibility("default")))
int nwmr_run_metrics(const double *t, const double *xe, const double *ye, const double *pe,
                      const double *tR, const double *tL, long n, const double *w, long *idx,
                      double *out) {
    const double *E[3] = {xe, ye, pe}, *Ut[2] = {tR, tL};
    double *a = malloc((n > 0 ? n : 1) * sizeof(double));    /* the terms of the sums */
    if (!a) { for (int i = 0; i < 18; i++) out[i] = NAN; return -1; }
    const long k = select_window(t, n, w[0], w[1], idx);
    /* a window of consecutive samples (t increases) is summed without the index table */
    const long *sx = k && idx[k - 1] - idx[0] == k - 1 ? NULL : idx;
    const long o = sx || !k ? 0 : idx[0];
    for (int c = 0; c < 3; c++) {
        out[3 * c] = sel_rms(E[c] + o, sx, k, a);
        out[3 * c + 1] = sel_max(E[c], idx, k);
        out[3 * c + 2] = k ? settling(t, E[c], idx, k, w[5 + c], w[4]) : NAN;
    }
    for (int u = 0; u < 2; u++) {
        out[9 + 3 * u] = sel_rms(Ut[u] + o, sx, k, a);
        out[9 + 3 * u + 1] = sel_max(Ut[u], idx, k);
        out[9 + 3 * u + 2] = sel_tv(Ut[u] + o, sx, k, a);
    }
    const long kr = select_window(t, n, w[2], w[3], idx);
    const long *rx = kr && idx[kr - 1] - idx[0] == kr - 1 ? NULL : idx;
    const long ro = rx || !kr ? 0 : idx[0];
    for (int c = 0; c < 3; c++) out[15 + c] = sel_rms(E[c] + ro, rx, kr, a);
    free(a);
    return 0;
}

/* The settling times alone (out[3 j + c] = nwmr_run_metrics' out[3 c + 2] with the bands
 * bands[3 j .. 3 j + 3)) for nb sets of bands over the window w[0..2) from w[4] (w as
 * nwmr_run_metrics'): a claims record's band factors, without the sums (issue 29). */
__attribute__((visibility("default")))
int nwmr_run_settling(const double *t, const double *xe, const double *ye, const double *pe, long n,
                      const double *w, long nb, const double *bands, long *idx, double *out) {
    const double *E[3] = {xe, ye, pe};
    const long k = select_window(t, n, w[0], w[1], idx);
    for (long j = 0; j < nb; j++)
        for (int c = 0; c < 3; c++)
            out[3 * j + c] = k ? settling(t, E[c], idx, k, bands[3 * j + c], w[4]) : NAN;
    return 0;
}
"""

_P, _S, _D, _L, _B = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_double, ctypes.c_long, ctypes.c_bool


class PlantCtx(ctypes.Structure):
    """The context of ``nwmr_plant_step`` (fields as in the C struct)."""
    _fields_ = [("set", _P), ("step", _P), ("get", _P), ("comp", _P), ("in_vr", _P),
                ("out_vr", _P), ("u", _P), ("times", _P), ("steps", _P), ("y", _P),
                ("ni", _S), ("no", _S), ("u_stride", _S), ("y_stride", _S), ("n", _L),
                ("v3", _L), ("f0", _B), ("f1", _B), ("f2", _B), ("f3", _D)]


class CtrlCtx(ctypes.Structure):
    """The context of ``nwmr_ctrl_step`` (fields as in the C struct)."""
    _fields_ = [("set", _P), ("step", _P), ("get", _P), ("comp", _P), ("in_vr", _P),
                ("out_vr", _P), ("inp", _P), ("out", _P), ("ni", _S), ("no", _S), ("h", _D),
                ("v3", _L), ("f0", _B), ("f1", _B), ("f2", _B), ("f3", _D), ("rec", _P),
                ("rec_left", _S)]


class LoopCtx(ctypes.Structure):
    """The context of ``nwmr_loop_run`` (fields as in the C struct)."""
    _fields_ = [("p", _P), ("c", _P), ("ref", _P), ("T", _P), ("N", _L), ("ix", _L), ("iy", _L),
                ("ip", _L), ("iv", _L), ("iw", _L), ("lim", _D), ("n", _L), ("code", _L)]


_CALLS = {1: "SetReal", 2: "DoStep", 3: "GetReal"}


def code(call, status):
    """The C functions' return code of FMI call ``call`` (1 set, 2 doStep, 3 get) that
    returned ``status`` (> Warning): 4 * status + call, the status capped at 2**28."""
    return 4 * min(status, 1 << 28) + call


def sample(set_in, do_step, get_out, comp, v3, in_vr, ni, inp, out_vr, no, out, t, h, flags):
    """The C ``sample`` made from Python, for the callers' path without a C compiler: set the
    ni inputs at address ``inp``, doStep(t, h), get the no outputs into address ``out``.

    Parameters
    ----------
    set_in, do_step, get_out : ctypes functions
        ``FMUInstance.raw_functions()``'s "set", "step", "get".
    comp : int
        the instance.
    v3 : bool
        FMI 3 (else 2).
    in_vr, out_vr, inp, out : int
        addresses of the value references and of the values.
    ni, no : int
        numbers of inputs and outputs.
    t, h : float
        s.
    flags : list of 4 int
        FMI 3 doStep's output flags (addresses of 3 bools and a double).

    Returns
    -------
    int
        0, or the same code the C returns (``code``, ``TERMINATE``).
    """
    if v3:
        if (st := set_in(comp, in_vr, ni, inp, ni)) > 1:
            return code(1, st)
        if (st := do_step(comp, t, h, True, *flags)) > 1:
            return code(2, st)
        if ctypes.c_bool.from_address(flags[1]).value:       # terminateSimulation
            return TERMINATE
        if (st := get_out(comp, out_vr, no, out, no)) > 1:
            return code(3, st)
    else:
        if (st := set_in(comp, in_vr, ni, inp)) > 1:
            return code(1, st)
        if (st := do_step(comp, t, h, 1)) > 1:
            return code(2, st)
        if (st := get_out(comp, out_vr, no, out)) > 1:
            return code(3, st)
    return 0


def call_name(code, fmi_version):
    """(FMI function name, status) of a non-zero, non-TERMINATE return code.

    Parameters
    ----------
    code : int
        4 * status + call, as returned by the C functions.
    fmi_version : int
        2 or 3.

    Returns
    -------
    tuple
        ("fmi2SetReal" / "fmi3SetFloat64" / ..., FMI status)
    """
    what = _CALLS[code & 3]
    if fmi_version == 3:
        what = what.replace("Real", "Float64")
    return f"fmi{fmi_version}{what}", code >> 2


_LIB = []
_LOCK = threading.Lock()


def _library():
    with _LOCK:
        if not _LIB:
            try:
                _LIB.append(_load())
            except (OSError, subprocess.SubprocessError):
                _LIB.append(None)
        return _LIB[0]


def functions():
    """(nwmr_plant_step, nwmr_ctrl_step) as ctypes functions of one pointer argument, compiled
    on first use; None when this machine cannot compile or load them (no gcc, read-only cache).

    Returns
    -------
    tuple or None
    """
    lib = _library()
    return None if lib is None else lib[:2]


def loop_function():
    """``nwmr_loop_run`` (the master's whole loop for a controller FMU, ``sim.engine``) as a
    ctypes function of one pointer argument (a ``LoopCtx``), or None without a C compiler."""
    lib = _library()
    return None if lib is None else lib[3]


def address(a):
    """The address of a numpy array's data, for a C call.

    ``a.ctypes.data`` builds numpy's ctypes helper object at each use (~3 us; a whole native
    run and its metrics took ~15 of them: ~50 us of a 4 ms run, issue 29); the buffer of a
    contiguous, writable array is read through ctypes directly (~1 us). Any other array
    (read-only, strided, empty) takes numpy's way.

    Parameters
    ----------
    a : numpy.ndarray

    Returns
    -------
    int
    """
    try:
        return ctypes.addressof(_BYTE.from_buffer(a))
    except (TypeError, ValueError, BufferError):
        return a.ctypes.data


_BYTE = ctypes.c_char


def metrics_function():
    """``nwmr_run_metrics`` (the flat metrics of one run with numpy's summation order, for
    ``sim.scoring``) as a ctypes function, or None without a C compiler.

    Returns
    -------
    ctypes function or None
        ``f(t, x_e, y_e, phi_e, tau_R, tau_L, n, w, idx, out) -> 0`` (-1: no memory for its
        scratch): addresses of float64 arrays (idx: n int64 of scratch, out: 18 float64), n the
        number of samples; see the C.
    """
    lib = _library()
    return None if lib is None else lib[2]


def settling_function():
    """``nwmr_run_settling`` (the settling times of one run for several sets of bands, as
    ``nwmr_run_metrics`` computes them) as a ctypes function, or None without a C compiler.

    Returns
    -------
    ctypes function or None
        ``f(t, x_e, y_e, phi_e, n, w, nb, bands, idx, out) -> 0``: w as ``metrics_function``'s,
        bands: 3 nb float64, out: 3 nb float64; see the C.
    """
    lib = _library()
    return None if lib is None else lib[4]


def _load():
    # a cache directory shared by machines of other architectures holds their builds beside
    digest = hashlib.sha256((_C + "-ffp-contract=off").encode()).hexdigest()[:16] + "-" + platform.machine()
    d = cache_dir() / "native"
    lib = d / f"nwmr_step-{digest}.so"
    if not lib.is_file():
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=d) as tmp:
            src = os.path.join(tmp, "t.c")
            out = os.path.join(tmp, "t.so")
            with open(src, "w") as fh:
                fh.write(_C)
            # no contraction into FMAs: the metrics must round as numpy does
            subprocess.run(["gcc", "-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-o", out,
                            src, "-lm"], check=True, capture_output=True, timeout=120)
            os.replace(out, lib)           # atomic: concurrent builders write the same bytes
    so = ctypes.CDLL(str(lib))
    out = []
    for name in ("nwmr_plant_step", "nwmr_ctrl_step"):
        f = getattr(so, name)
        f.argtypes = [ctypes.c_void_p]
        f.restype = ctypes.c_int
        out.append(f)
    f = so.nwmr_run_metrics
    f.argtypes = [ctypes.c_void_p] * 6 + [ctypes.c_long] + [ctypes.c_void_p] * 3
    f.restype = ctypes.c_int
    out.append(f)
    f = so.nwmr_loop_run
    f.argtypes = [ctypes.c_void_p]
    f.restype = ctypes.c_int
    out.append(f)
    f = so.nwmr_run_settling
    f.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_long, ctypes.c_void_p, ctypes.c_long] + [ctypes.c_void_p] * 3
    f.restype = ctypes.c_int
    out.append(f)
    return tuple(out)
