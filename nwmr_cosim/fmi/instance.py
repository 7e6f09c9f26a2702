"""The one FMU-instance layer: every FMU this package runs is extracted, instantiated,
initialised, stepped, reset and freed here (issue 10, item 1).

    inst = open_fmu(path, kind="cs", instance_name="plant")    # FMI2Instance or FMI3Instance
    inst.initialize(start_time=0.0, stop_time=20.0, parameters={"dm": 3.6, "n_substeps": 4})
    y = inst.get_real([vr_x, vr_y])
    inst.reset(); ...; inst.close()

One class per FMI version, as fmpy has one wrapper per version. Only this module touches
fmpy's ``FMU2Slave`` / ``FMU2Model`` / ``FMU3Slave`` / ``FMU3Model`` and their ``instantiate``
(``tests/test_fmu_instance.py`` scans the package for other uses).

- **Extraction**: once per process and FMU file (key: real path, size, mtime), shared by every
  instance of that file, reference counted: the directory is removed when the last instance
  closes, at interpreter exit (``atexit``) and at the exit of a multiprocessing child (dask
  and ``concurrent.futures`` workers leave through ``multiprocessing.util``'s finalizers, not
  ``atexit``). Directories are named ``nwmr-fmu-<pid>-*``; one whose process is gone (a worker
  killed with SIGKILL) is removed by the next process that extracts (by a forked child of it,
  ``core.signals.remove_stale_tempdirs_aside``, which it waits for at its exit). An FMU whose
  modelDescription says ``canBeInstantiatedOnlyOncePerProcess`` gets a private copy per
  instance (a second load of the same file would share its globals).
- **Logging**: FMI 2 instances take their callbacks from ``fmi.log`` (the one process-wide
  logger fmpy's varargs proxy allows); FMI 3 instances get a callback that routes through a
  weak reference. Either way messages land in the instance's own log (``log_text()``).
- **Errors**: a call that returns Discard / Error / Fatal raises ``FMUError`` with the FMU's log
  (Warning passes, as in fmpy). ``check(what, status, t)`` does the same for raw calls.
- **Hot path**: ``raw_functions()`` gives private ctypes function objects for set-real, do-step
  and get-real with void-pointer argument types, so a master calls the C functions directly.

Examples
--------
>>> from nwmr_cosim.fmi.plant import bundled_fmu
>>> from nwmr_cosim.fmi.instance import open_fmu
>>> inst = open_fmu(bundled_fmu(2), kind="cs", instance_name="doc")
>>> _ = inst.initialize(parameters={"x0": 1.0})
>>> inst.get_real([inst.vr("x")])      # m
[1.0]
>>> inst.close()
"""

from __future__ import annotations

import atexit
import collections
import ctypes
import multiprocessing.util as mpu
import os
import shutil
import sys
import threading
import weakref

from fmpy import extract, fmi2, fmi3
from fmpy.fmi1 import FMICallException

from ..core.errors import FMUError, UserError
from ..core.signals import pid_tempdir, remove_stale_tempdirs_aside
from . import log as fmi2_log
from .description import read_description

__all__ = ["FMUInstance", "FMI2Instance", "FMI3Instance", "open_fmu", "extraction_dirs",
           "STATUS_LABELS"]

STATUS_LABELS = {2: "discard", 3: "error", 4: "fatal"}
_INTEGER_TYPES = ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64",
                  "UInt64", "Enumeration")
_PREFIX = "nwmr-fmu-"


# --------------------------------------------------------------------------------------------
# extraction: once per process and file, removed when no instance needs it
# --------------------------------------------------------------------------------------------
_EXTRACTED = {}          # key -> [directory, reference count]
_LOCK = threading.Lock()
_SWEPT = []


def _key(path):
    st = os.stat(path)
    return (os.path.realpath(path), st.st_size, st.st_mtime_ns)


def _sweep_stale():
    """Remove extraction directories of processes that no longer exist (killed workers), in a
    forked child when this process has one thread (listing the temp dir is 20-30 ms of
    CPU when it is crowded: not on the way to this process's first run)."""
    if _SWEPT:
        return
    _SWEPT.append(True)
    remove_stale_tempdirs_aside(_PREFIX)


def _extract(path, private=False):
    """(directory, key) of the extracted FMU; key is None for a private copy."""
    with _LOCK:
        _sweep_stale()
        _arm()
        key = None if private else _key(path)
        entry = _EXTRACTED.get(key) if key is not None else None
        if entry is not None and os.path.isdir(entry[0]):
            entry[1] += 1
            return entry[0], key
        # new, or removed behind our back (a temp cleaner): extract again into the same place
        d = entry[0] if entry is not None else pid_tempdir(_PREFIX)
        try:
            os.makedirs(d, exist_ok=True)
            extract(path, unzipdir=d)
        except Exception as exc:
            if entry is None:
                shutil.rmtree(d, ignore_errors=True)
            raise UserError(f"FMU '{path}' cannot be extracted: {exc}") from None
        if key is None:
            key = ("private", d)
        if entry is not None:
            entry[1] += 1
        else:
            _EXTRACTED[key] = [d, 1]
        return d, key


def _release(key):
    with _LOCK:
        entry = _EXTRACTED.get(key)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] <= 0:
            del _EXTRACTED[key]
            shutil.rmtree(entry[0], ignore_errors=True)


def _remove_all():
    with _LOCK:
        for d, _ in _EXTRACTED.values():
            shutil.rmtree(d, ignore_errors=True)
        _EXTRACTED.clear()


def extraction_dirs():
    """The extraction directories this process holds now (list of paths)."""
    with _LOCK:
        return [d for d, _ in _EXTRACTED.values()]


_ARMED = []


def _arm():
    """Remove this process's extractions when it ends. multiprocessing children (dask,
    ProcessPoolExecutor) leave through os._exit after multiprocessing's own finalizers, skipping
    atexit, and a forked child starts with that registry cleared: so register per process, at
    its first extraction."""
    if _ARMED:
        return
    _ARMED.append(True)
    try:
        mpu.Finalize(None, _remove_all, exitpriority=100)
    except Exception:   # pragma: no cover
        pass


def _forget_inherited():
    # a forked child inherits the parent's table: those directories are the parent's to remove
    global _LOCK
    _LOCK = threading.Lock()
    _EXTRACTED.clear()
    _ARMED.clear()
    _LIVE.clear()            # and those instances are the parent's to free


_LIVE = weakref.WeakSet()       # every FMUInstance not yet collected
atexit.register(_remove_all)


def _free_live():
    """Free every instance still alive while the interpreter can still run the FMUs' Python
    callbacks (registered after ``_remove_all``, so it runs before it)."""
    for inst in list(_LIVE):
        try:
            inst.free()
        except BaseException:     # noqa: BLE001 - a Ctrl-C here must not stop the others
            pass


atexit.register(_free_live)
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_inherited)


# --------------------------------------------------------------------------------------------
# the instance
# --------------------------------------------------------------------------------------------
class FMUInstance:
    """One instantiated FMU (base of FMI2Instance / FMI3Instance; build with ``open_fmu``).

    Parameters
    ----------
    path : str
        the .fmu file.
    kind : {"cs", "me"}
        co-simulation or model exchange.
    instance_name : str
        FMI instance name.
    model_description : fmpy ModelDescription, optional
        already read (else read here).
    logging_on : bool
        the FMU's loggingOn flag.

    Attributes
    ----------
    fmu : fmpy FMU2Slave / FMU2Model / FMU3Slave / FMU3Model
        the wrapped object (for calls this layer does not wrap, e.g. ME derivatives).
    model_description, vars (name -> ScalarVariable), fmi_version, kind, path.
    """

    fmi_version = 0
    _REAL = ""

    def __init__(self, path, kind="cs", instance_name="fmu", model_description=None,
                 logging_on=False):
        if kind not in ("cs", "me"):
            raise UserError(f"kind = {kind!r} is unknown; allowed: 'cs', 'me'")
        self.path = str(path)
        md = model_description if model_description is not None else read_description(self.path)
        self.model_description = md
        iface = md.coSimulation if kind == "cs" else md.modelExchange
        if iface is None:
            what = "co-simulation" if kind == "cs" else "model exchange"
            raise UserError(f"FMU '{self.path}' does not support {what}")
        self.kind = kind
        self.model_identifier = iface.modelIdentifier
        self.vars = {v.name: v for v in md.modelVariables}
        self.instance_name = instance_name
        self.logging_on = bool(logging_on)
        self._log = collections.deque(maxlen=200)
        self._plans = {}        # set_values' plans by the names set
        self.n_messages = 0
        self.fmu = None
        self._key = None
        once = bool(getattr(iface, "canBeInstantiatedOnlyOncePerProcess", False))
        self.unzip_dir, self._key = _extract(self.path, private=once)
        self._finalizer = weakref.finalize(self, _release, self._key)
        self._instantiate()
        _LIVE.add(self)

    # -- log -----------------------------------------------------------------------------------
    def log_message(self, status, category, message):
        """Keep one message of the FMU (the sink ``fmi.log`` routes this instance's FMI 2
        messages to; FMI 3 instances call it from their own callback).

        Parameters
        ----------
        status : int
            FMI status of the message (0 OK ... 4 Fatal).
        category, message : bytes or str
            As the FMU passed them.
        """
        self._log.append(fmi2_log.format_message(status, category, message))
        self.n_messages += 1

    def log_text(self, last=None):
        """The FMU's messages since the last ``clear_log`` (newest ``last`` if given), one a line."""
        lines = list(self._log)
        return "\n".join(lines[-last:] if last else lines)

    def messages_since(self, count):
        """Messages logged after ``n_messages`` was ``count`` (list of str)."""
        new = self.n_messages - count
        return list(self._log)[-new:] if new > 0 else []

    def clear_log(self):
        """Forget the messages so far (a run's error then carries that run's messages only)."""
        self._log.clear()

    # -- errors --------------------------------------------------------------------------------
    def call(self, what, fn, *args):
        """Run an fmpy call; an exception (fmpy raises on Discard/Error/Fatal) becomes FMUError
        with the FMU's log."""
        try:
            return fn(*args)
        except FMUError:
            raise
        except Exception as exc:
            raise FMUError(f"{what} failed ({exc})", log=self.log_text()) from None

    def check(self, what, status, t=None):
        """Raise FMUError for a raw call's status > Warning (t: time in s, for the message)."""
        if status > 1:
            label = STATUS_LABELS.get(status, f"status {status}")
            at = f" at t = {t:.6g} s" if t is not None else ""
            raise FMUError(f"{what} returned {label}{at}", log=self.log_text())

    # -- life cycle ----------------------------------------------------------------------------
    @property
    def alive(self):
        return self.fmu is not None

    @property
    def component(self):
        return self.fmu.component

    def initialize(self, start_time=0.0, stop_time=None, parameters=None):
        """Set parameters (by their type in the modelDescription), enter and exit initialisation
        mode (and, for model exchange, continuous-time mode).

        Parameters
        ----------
        start_time, stop_time : float
            s (stop_time None: not defined).
        parameters : dict
            variable name -> value (SI; ints for Integer, bools for Boolean variables).
        """
        self.set_values(parameters or {})
        self._enter_initialization(start_time, stop_time)
        self.call("exitInitializationMode", self.fmu.exitInitializationMode)
        if self.kind == "me":
            self.call("enterContinuousTimeMode", self.fmu.enterContinuousTimeMode)

    def set_values(self, values):
        """Set variables by name, each with the setter of its declared type."""
        names = tuple(values)
        plan = self._plans.get(names)
        if plan is None:
            plan = self._plan(names)
        reals, real_vrs, others = plan
        vals = list(values.values())
        if reals:
            self.call("set parameters", self._set_reals, real_vrs, [vals[i] for i in reals])
        for typ, items in others:
            # one call per variable: the FMU refuses the first bad one by name, and a refused
            # call leaves it in its error state (a call for the whole group could not say which)
            setter = self._raw_setter() if typ == "Integer" else self._setter(typ)
            conv = bool if typ == "Boolean" else int
            for i, var in items:
                self.call(f"set parameter {var.name}", setter, [var.valueReference], [conv(vals[i])])

    def value_plan(self, names):
        """How ``set_values`` sets the variables `names` (a sequence of names): (positions of
        the reals, their value references, [(type, [(position, variable)])] of the rest, by type
        as they come), remembered; for a caller that sets them itself (``sim.whole_run``'s
        batches of runs in one C call)."""
        plan = self._plans.get(tuple(names))
        return plan if plan is not None else self._plan(tuple(names))

    def _plan(self, names):
        """(positions of the reals, their value references, [(type, [(position, variable)])] of
        the rest) of a sequence of variable names, remembered: a run sets the same ~60 names as the
        run before it, and sorting them costs more than setting them (issue 29)."""
        reals, groups = [], {}
        for i, name in enumerate(names):
            var = self.vars.get(name)
            if var is None:
                raise UserError(f"variable {name!r} is not in the FMU '{os.path.basename(self.path)}'")
            if var.type in _INTEGER_TYPES or var.type == "Boolean":
                groups.setdefault(var.type, []).append((i, var))    # by type, as they come
            else:
                reals.append(i)
        vrs = [self.vars[names[i]].valueReference for i in reals]
        plan = (reals, (ctypes.c_uint32 * len(vrs))(*vrs), list(groups.items()))
        if len(self._plans) >= 16:
            self._plans.clear()
        self._plans[names] = plan
        return plan

    def _set_reals(self, vrs, values):
        """``set_real`` of a plan's value references (a ctypes array) through the raw C function:
        fmpy's setReal wrapper builds both ctypes arrays anew at each call (~15 us for a whole
        run's ~40 parameters; issue 29). The same conversion (float, inside the caller's
        ``call``) and, on a status above Warning, the same message as fmpy's path."""
        v = (ctypes.c_double * len(values))(*[float(x) for x in values])
        self.call(f"set{self._REAL}", self._raw_set_reals, vrs, v)

    def _raw_set_reals(self, vrs, v):
        status = self._raw_set_real(vrs, v)
        if status > 1:           # fmpy's rule (> Warning) and its exception, so its message
            raise FMICallException(function=f"fmi{self.fmi_version}Set{self._REAL}", status=status)

    def _raw_setter(self):
        """``_setter("Integer")`` through fmpy's ctypes function without its wrapper: the same
        ctypes conversion of the values as fmpy's and, on a status above Warning, fmpy's
        exception (its message)."""
        f, ctype, name = self._raw_int()

        def setter(vr, value):
            status = f(self.component, (ctypes.c_uint32 * len(vr))(*vr), len(vr),
                       (ctype * len(vr))(*value), *self._counts(len(vr)))
            if status > 1:
                raise FMICallException(function=name, status=status)
        return setter

    def reset(self):
        """fmiReset; an instance that cannot be reset (Fatal) is freed and instantiated anew."""
        try:
            self.call("reset", self.fmu.reset)
        except FMUError:
            self.free()
            self._instantiate()
        self._log.clear()

    def terminate(self):
        """fmiTerminate (the instance can then be reset or freed)."""
        self.call("terminate", self.fmu.terminate)

    def free(self):
        """fmiFreeInstance (idempotent); the extraction is kept until ``close``."""
        if self.fmu is not None:
            # let go of it first: a KeyboardInterrupt inside fmpy's freeInstance (a Ctrl-C at
            # interpreter exit) must not leave it here to be freed a second time (double free)
            fmu, self.fmu = self.fmu, None
            try:
                fmu.freeInstance()
            except Exception:
                pass
        fmi2_log.release(getattr(self, "_log_key", None))

    def close(self):
        """Free the instance and release the extracted directory."""
        self.free()
        fin = getattr(self, "_finalizer", None)
        if fin is not None:
            fin()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        # once the interpreter is finalizing, a call into the FMU is unsafe: fmpy's FMI 2
        # callbacks (allocateMemory, freeMemory, the logger) are Python thunks, and a thunk run
        # then aborts the process ("Fatal Python error: PyThreadState_Get", seen after a Ctrl-C
        # during `analyze`). The instances still alive were freed at exit (_free_live); one made
        # later goes with the process's memory.
        if sys.is_finalizing():
            return
        try:
            self.free()
        except Exception:
            pass

    def raw_functions(self):
        """{"set", "get", "step"}: the instance's set-real, get-real and do-step C functions as
        private ctypes objects with void-pointer arguments (made once per instantiation)."""
        cache = getattr(self, "_raw_cache", None)
        if cache is None or cache[0] is not self.fmu:
            cache = self._raw_cache = (self.fmu, self._raw_functions())
        return cache[1]

    # -- values --------------------------------------------------------------------------------
    def vr(self, name):
        """Value reference of a variable, by name."""
        try:
            return self.vars[name].valueReference
        except KeyError:
            raise UserError(f"unknown variable {name!r} in the FMU '{os.path.basename(self.path)}'") from None

    def get_real(self, vrs):
        """Values (list of float, SI) of real / Float64 variables by value reference."""
        return self.call(f"get{self._REAL}", getattr(self.fmu, "get" + self._REAL), list(vrs))

    def set_real(self, vrs, values):
        """Set real / Float64 variables by value reference (values in SI)."""
        return self.call(f"set{self._REAL}", getattr(self.fmu, "set" + self._REAL), list(vrs),
                         [float(x) for x in values])

    def do_step(self, t, h):
        """One co-simulation step from t over h (s)."""
        return self.call(f"doStep at t = {t!r}", self.fmu.doStep, t, h)

    # -- FMU state -----------------------------------------------------------------------------
    def get_state(self):
        """A copy of the FMU's state (fmiGetFMUState); free it with ``free_state``."""
        return self.call("getFMUState", self.fmu.getFMUState)

    def set_state(self, state):
        """Restore a state from ``get_state`` / ``deserialize_state``."""
        self.call("setFMUState", self.fmu.setFMUState, state)

    def free_state(self, state):
        """Release a state from ``get_state``."""
        self.call("freeFMUState", self.fmu.freeFMUState, state)

    def serialize_state(self, state):
        """bytes of an FMU state."""
        return self.call("serializeFMUState", self._serialize, state)

    def deserialize_state(self, data):
        """An FMU state from ``serialize_state`` bytes."""
        return self.call("deserializeFMUState", self._deserialize, data)


def _drop_pythonfmu_global(fmu):
    """Work around a use after free in pythonfmu's binary (0.7): it keeps the interpreter state
    in a static ``shared_ptr`` and assigns it once more from an ``__attribute__((destructor))``
    (``finalizePythonInterpreter``) that runs at exit after the C++ static destructors freed
    it. valgrind shows the invalid read every time; glibc aborts the exiting process now and
    then ("corrupted double-linked list", exit -6). Every pythonfmu instance holds its own
    reference to that state, so letting go of the global one right after instantiation
    changes nothing while instances live and leaves nothing for the exit to free twice.
    FMUs without that function (every other FMU) are untouched."""
    try:
        release = fmu.dll.finalizePythonInterpreter
    except AttributeError:
        return
    release.argtypes = []
    release.restype = None
    release()


class FMI2Instance(FMUInstance):
    """An FMI 2.0 instance (fmpy FMU2Slave / FMU2Model)."""

    fmi_version = 2
    _REAL = "Real"

    def _instantiate(self):
        cls = fmi2.FMU2Slave if self.kind == "cs" else fmi2.FMU2Model
        fmu = cls(guid=self.model_description.guid, unzipDirectory=self.unzip_dir,
                  modelIdentifier=self.model_identifier, instanceName=self.instance_name)
        # the one process-wide logger routes this instance's messages back to self
        self._callbacks, self._log_key = fmi2_log.callbacks(self)
        self.call("fmi2Instantiate", lambda: fmu.instantiate(callbacks=self._callbacks,
                                                             loggingOn=self.logging_on))
        self.fmu = fmu
        _drop_pythonfmu_global(fmu)

    def initialize(self, start_time=0.0, stop_time=None, parameters=None):
        # FMI 2 wants setupExperiment before the parameters (the order fmpy and today's code use)
        fmu = self.fmu
        self.call("fmi2SetupExperiment", lambda: fmu.setupExperiment(startTime=start_time,
                                                                    stopTime=stop_time))
        self.set_values(parameters or {})
        self.call("fmi2EnterInitializationMode", fmu.enterInitializationMode)
        self.call("exitInitializationMode", fmu.exitInitializationMode)
        if self.kind == "me":
            self.call("fmi2EnterContinuousTimeMode", fmu.enterContinuousTimeMode)

    def _setter(self, typ):
        return self.fmu.setBoolean if typ == "Boolean" else self.fmu.setInteger

    def _raw_set_real(self, vrs, v):
        return self.raw_functions()["set"](self.component, vrs, len(vrs), v)

    def _raw_int(self):
        return self.fmu.dll.fmi2SetInteger, fmi2.fmi2Integer, "fmi2SetInteger"

    @staticmethod
    def _counts(n):
        return ()

    def _raw_functions(self):
        """{"set", "get", "step"}: private ctypes functions fmi2SetReal(c, vr*, n, values*),
        fmi2GetReal(c, vr*, n, values*), fmi2DoStep(c, t, h, 1) with void-pointer arguments."""
        vp = ctypes.c_void_p
        spec = {"set": ("fmi2SetReal", [vp, vp, ctypes.c_size_t, vp]),
                "get": ("fmi2GetReal", [vp, vp, ctypes.c_size_t, vp]),
                "step": ("fmi2DoStep", [vp, ctypes.c_double, ctypes.c_double, ctypes.c_int])}
        return _raw(self.fmu, spec)

    def _serialize(self, state):
        return bytes(self.fmu.serializeFMUstate(state))

    def _deserialize(self, data):
        return self.fmu.deSerializeFMUstate(data)


class FMI3Instance(FMUInstance):
    """An FMI 3.0 instance (fmpy FMU3Slave / FMU3Model)."""

    fmi_version = 3
    _REAL = "Float64"

    def _instantiate(self):
        cls = fmi3.FMU3Slave if self.kind == "cs" else fmi3.FMU3Model
        fmu = cls(guid=self.model_description.instantiationToken, unzipDirectory=self.unzip_dir,
                  modelIdentifier=self.model_identifier, instanceName=self.instance_name)
        ref = weakref.ref(self)       # no cycle instance -> fmu -> callback -> instance

        def log(env, status, category, message):
            owner = ref()
            if owner is not None:
                owner.log_message(status, category, message)

        name = "fmi3InstantiateCoSimulation" if self.kind == "cs" else "fmi3InstantiateModelExchange"
        self.call(name, lambda: fmu.instantiate(loggingOn=self.logging_on, logMessage=log))
        self.fmu = fmu

    def _enter_initialization(self, start_time, stop_time):
        fmu = self.fmu
        self.call("fmi3EnterInitializationMode",
                  lambda: fmu.enterInitializationMode(startTime=start_time, stopTime=stop_time))

    def _setter(self, typ):
        return getattr(self.fmu, "set" + ("Int64" if typ == "Integer" else typ))

    def _raw_set_real(self, vrs, v):
        return self.raw_functions()["set"](self.component, vrs, len(vrs), v, len(v))

    def _raw_int(self):
        return self.fmu.dll.fmi3SetInt64, fmi3.fmi3Int64, "fmi3SetInt64"

    @staticmethod
    def _counts(n):
        return (n,)

    def _raw_functions(self):
        """{"set", "get", "step"}: private ctypes functions fmi3SetFloat64(c, vr*, n, v*, n),
        fmi3GetFloat64(c, vr*, n, v*, n), fmi3DoStep(c, t, h, True, 4 out-pointers)."""
        vp = ctypes.c_void_p
        spec = {"set": ("fmi3SetFloat64", [vp, vp, ctypes.c_size_t, vp, ctypes.c_size_t]),
                "get": ("fmi3GetFloat64", [vp, vp, ctypes.c_size_t, vp, ctypes.c_size_t]),
                "step": ("fmi3DoStep", [vp, ctypes.c_double, ctypes.c_double, ctypes.c_bool,
                                        vp, vp, vp, vp])}
        return _raw(self.fmu, spec)

    def _serialize(self, state):
        return bytes(self.fmu.serializeFMUState(state))

    def _deserialize(self, data):
        return self.fmu.deserializeFMUState(data)


def _raw(fmu, spec):
    # dll[name] makes a new function object: fmpy's own stay untouched
    out = {}
    for k, (name, argtypes) in spec.items():
        f = fmu.dll[name]
        f.argtypes = argtypes
        f.restype = ctypes.c_int
        out[k] = f
    return out


def open_fmu(path, kind="cs", instance_name="fmu", model_description=None, logging_on=False):
    """Extract (once per process) and instantiate an FMU.

    Parameters
    ----------
    path : str or Path
        the .fmu file.
    kind : {"cs", "me"}
        co-simulation or model exchange.
    instance_name : str
        FMI instance name.
    model_description : fmpy ModelDescription, optional
        already read (saves a second read).
    logging_on : bool
        the FMU's loggingOn flag.

    Returns
    -------
    FMI2Instance or FMI3Instance
        instantiated, not yet initialised (call ``initialize``).
    """
    md = model_description if model_description is not None else read_description(path)
    major = str(md.fmiVersion).split(".")[0]
    cls = {"2": FMI2Instance, "3": FMI3Instance}.get(major)
    if cls is None:
        raise UserError(f"FMU '{path}' is FMI {md.fmiVersion}; allowed: FMI 2.0 or 3.0")
    return cls(path, kind=kind, instance_name=instance_name, model_description=md,
               logging_on=logging_on)
