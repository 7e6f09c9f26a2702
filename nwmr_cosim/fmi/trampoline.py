"""C hot paths of the loop: one ctypes call per FMU sample instead of three.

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

__all__ = ["functions", "PlantCtx", "CtrlCtx", "call_name", "code", "TERMINATE", "CLOSED"]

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


def functions():
    """(nwmr_plant_step, nwmr_ctrl_step) as ctypes functions of one pointer argument, compiled
    on first use; None when this machine cannot compile or load them (no gcc, read-only cache).

    Returns
    -------
    tuple or None
    """
    with _LOCK:
        if not _LIB:
            try:
                _LIB.append(_load())
            except (OSError, subprocess.SubprocessError):
                _LIB.append(None)
        return _LIB[0]


def _load():
    # a cache directory shared by machines of other architectures holds their builds beside
    digest = hashlib.sha256(_C.encode()).hexdigest()[:16] + "-" + platform.machine()
    d = cache_dir() / "native"
    lib = d / f"nwmr_step-{digest}.so"
    if not lib.is_file():
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=d) as tmp:
            src = os.path.join(tmp, "t.c")
            out = os.path.join(tmp, "t.so")
            with open(src, "w") as fh:
                fh.write(_C)
            subprocess.run(["gcc", "-std=c99", "-O2", "-fPIC", "-shared", "-o", out, src],
                           check=True, capture_output=True, timeout=120)
            os.replace(out, lib)           # atomic: concurrent builders write the same bytes
    so = ctypes.CDLL(str(lib))
    out = []
    for name in ("nwmr_plant_step", "nwmr_ctrl_step"):
        f = getattr(so, name)
        f.argtypes = [ctypes.c_void_p]
        f.restype = ctypes.c_int
        out.append(f)
    return tuple(out)
