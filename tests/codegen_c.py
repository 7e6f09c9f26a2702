"""Test helper: compile CasADi functions to C with gcc and call them through ctypes.

No pytest in here: tests/test_codegen.py and examples' test use it.
"""

import ctypes
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

# the C standard library headers (C11); generated code may include nothing else
STANDARD_HEADERS = {
    "assert.h", "complex.h", "ctype.h", "errno.h", "fenv.h", "float.h", "inttypes.h",
    "iso646.h", "limits.h", "locale.h", "math.h", "setjmp.h", "signal.h", "stdalign.h",
    "stdarg.h", "stdatomic.h", "stdbool.h", "stddef.h", "stdint.h", "stdio.h", "stdlib.h",
    "stdnoreturn.h", "string.h", "tgmath.h", "threads.h", "time.h", "uchar.h", "wchar.h",
    "wctype.h"}

_INT = ctypes.c_longlong        # casadi_int (long long int by default)
_DBL_P = ctypes.POINTER(ctypes.c_double)


def have_gcc():
    return shutil.which("gcc") is not None


def includes(c_source):
    """Headers named by #include lines of a C source text."""
    return re.findall(r'^\s*#\s*include\s*[<"]([^>"]+)[>"]', c_source, flags=re.M)


def compile_functions(functions, workdir, stem="gen"):
    """Generate one C file for the casadi Functions, build a shared library (gcc -O2, no
    -ffast-math, -lm) and return (ctypes.CDLL, C source text)."""
    import casadi as ca
    workdir = Path(workdir)
    gen = ca.CodeGenerator(f"{stem}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    c_file = Path(gen.generate(str(workdir) + "/"))
    so = workdir / f"lib{stem}.so"
    subprocess.run(["gcc", "-O2", "-fPIC", "-shared", "-o", str(so), str(c_file), "-lm"],
                   check=True, capture_output=True, text=True)
    return ctypes.CDLL(str(so)), c_file.read_text()


class CFunction:
    """A generated casadi function in a shared library, called with float64 vectors."""

    def __init__(self, lib, function):
        self.name = function.name()
        self.f = getattr(lib, self.name)
        self.f.restype = ctypes.c_int
        work = getattr(lib, self.name + "_work")
        work.restype = ctypes.c_int
        sz = [_INT(), _INT(), _INT(), _INT()]
        assert work(*[ctypes.byref(s) for s in sz]) == 0
        n_arg, n_res, n_iw, n_w = (s.value for s in sz)
        self.n_in = [function.numel_in(i) for i in range(function.n_in())]
        self.n_out = [function.numel_out(i) for i in range(function.n_out())]
        self._arg = (_DBL_P * max(n_arg, 1))()
        self._res = (_DBL_P * max(n_res, 1))()
        self._iw = (_INT * max(n_iw, 1))()
        self._w = (ctypes.c_double * max(n_w, 1))()

    def __call__(self, *inputs):
        ins = [np.ascontiguousarray(np.asarray(v, dtype=float).reshape(n))
               for v, n in zip(inputs, self.n_in)]
        outs = [np.zeros(n) for n in self.n_out]
        for i, a in enumerate(ins):
            self._arg[i] = a.ctypes.data_as(_DBL_P)
        for i, a in enumerate(outs):
            self._res[i] = a.ctypes.data_as(_DBL_P)
        status = self.f(self._arg, self._res, self._iw, self._w, 0)
        if status != 0:
            raise RuntimeError(f"{self.name} returned {status}")
        return outs
