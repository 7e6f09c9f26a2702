"""A controller FMU (FMI 2.0 or 3.0 co-simulation) that steps like a Python controller.

    with FMUController("NWMR_AFNTSMDC.fmu", parameters={"rho": 0.7}) as fc:
        res = master.run(fc, trajectory, 20.0)          # the same loop as a Python controller

The FMU has the controller contract of ``export.fmus`` (native or pythonfmu): inputs
PLANT_SIGNALS + REFERENCE_SIGNALS (12 Reals), outputs tau_R, tau_L and the controller's
diagnostics. One ``step(t, ...)`` is one controller sample: set the 12 inputs, doStep(t,
period), read the outputs (inputs at t_n -> torques u_n held over [t_n, t_n + h]).

Hot path (issue 11, item 8): a step is one set-real of all 12 inputs, the do-step and one
get-real of every output, on buffers prepared once, so it allocates nothing but the returned
tuple. The three calls are one ctypes call to ``fmi.trampoline``'s ``nwmr_ctrl_step`` (a ctypes
call costs about 0.45 us here, as much as the native AFNTSMDC sample itself); Python stores t
and the 12 inputs into the input buffer (a ctypes double argument costs ~0.12 us, a buffer
store ~0.03 us). Without a C compiler the three ctypes calls are made from Python (same
values, slower). All outputs (torques and diagnostics) come back in the one get-real call;
while the loop records (``start_recording``) the C copies them into the next row of an array,
so recording costs no Python per step; ``diagnostics()`` builds the dict from the buffer.
"""

from __future__ import annotations

import ctypes
import functools
import math

import numpy as np

from ..core import args
from ..core.errors import FMUError, UserError, UserTypeError
from . import trampoline
from .description import read_description
from .instance import STATUS_LABELS, open_fmu
from .ports import PLANT_SIGNALS, REFERENCE_SIGNALS

__all__ = ["FMUController"]

class FMUController:
    """A controller FMU driven through ``fmi.instance``, with the Python controller interface.

    ``step(t, x, y, phi, v, omega, ref)`` sets the 12 inputs, calls doStep(t, period) and
    returns (tau_R, tau_L) in N.m, so ``Master.run(FMUController(path), ...)`` runs the same
    loop as with the Python controller. ``reset()`` (called by the master before every run)
    instantiates on first use, later calls fmiReset, then sets ``parameters`` and initialises.
    An FMI error status raises FMUError with the FMU's log.

    Parameters
    ----------
    path : str or Path
        The controller FMU (FMI 2.0 or 3.0, co-simulation).
    parameters : dict, optional
        FMU parameter name -> value, set at every reset (SI; vector elements as ``K1[1]``).
    instance_name : str
        FMI instance name.
    fast : bool
        Step through the C trampoline (one ctypes call a sample) when gcc is available;
        False: three ctypes calls from Python (the reference path, same values).

    Raises
    ------
    UserError
        The path does not exist or is not a controller FMU with the controller's ports.
    FMUError
        An FMI call of the FMU returned an error status (the FMU's log in the message).

    Examples
    --------
    ``FMUController(nc.export_controller("CKC", "ckc.fmu"))`` steps the exported FMU where a
    Python controller would step; a missing file is one line:

    >>> import nwmr_cosim as nc
    >>> nc.FMUController("/nonexistent.fmu")
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserError: FMU '/nonexistent.fmu' does not exist
    """

    def __init__(self, path, parameters=None, instance_name="controller", fast=True):
        self.path = str(args.path("path", path, "a controller .fmu file"))
        if parameters is not None and not isinstance(parameters, dict):
            raise UserTypeError(f"parameters = {args.shown(parameters)} is not a dict; allowed: "
                                "None or {parameter name: value}")
        args.text("instance_name", instance_name)
        args.flag("fast", fast)
        md = read_description(self.path)
        major = str(md.fmiVersion).split(".")[0]
        if md.coSimulation is None or major not in ("2", "3"):
            raise UserError(f"FMU '{self.path}' is not an FMI 2.0 or 3.0 co-simulation FMU")
        self.model_description = md
        self.fmi_version = int(major)
        self.name = md.modelName
        self.vars = {v.name: v for v in md.modelVariables}
        missing = [n for n in PLANT_SIGNALS + REFERENCE_SIGNALS
                   if n not in self.vars or self.vars[n].causality != "input"]
        if missing:
            raise UserError(f"FMU '{self.path}' is not a controller FMU: it lacks the inputs "
                            + ", ".join(missing))
        self.inputs = list(PLANT_SIGNALS + REFERENCE_SIGNALS)
        self.outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        if self.outputs[:2] != ["tau_R", "tau_L"]:
            raise UserError(f"FMU '{self.path}' is not a controller FMU: its first outputs are "
                            f"{self.outputs[:2]}; allowed: tau_R, tau_L")
        self.parameters = {}
        self.period = float(md.defaultExperiment.stepSize) if md.defaultExperiment else 0.01
        self.use_parameters(parameters or {})
        vrt = ctypes.c_uint32
        n_in, n_out = len(self.inputs), len(self.outputs)
        self._in_vr = (vrt * n_in)(*[self.vars[n].valueReference for n in self.inputs])
        self._out_vr = (vrt * n_out)(*[self.vars[n].valueReference for n in self.outputs])
        self._in_buf = (ctypes.c_double * (n_in + 1))()      # t, then the inputs
        self._out_buf = (ctypes.c_double * n_out)()
        self._in = memoryview(self._in_buf).cast("B").cast("d")
        self._out = memoryview(self._out_buf).cast("B").cast("d")
        self._flags = [ctypes.c_bool() for _ in range(3)] + [ctypes.c_double()]
        self._diag_names = tuple(self.outputs[2:])
        self._diag_dict = self._dict_maker(self._diag_names, 2)
        self.diagnostics = functools.partial(self._diag_dict, self._out)   # no method layer
        self._inst = None
        self._instance_name = instance_name
        self._raw = None
        self._ctx = None
        self._rec = None          # start_recording's array (the trampoline writes into it)
        self._rec_n = 0
        self.fast = bool(fast)

    # -- configuration ---------------------------------------------------------------------
    def use_parameters(self, parameters):
        """Replace the parameters set at every reset (validated by name; the FMU checks the
        values). A ``period`` among them is also the doStep step size (s).

        Parameters
        ----------
        parameters : dict
            FMU parameter name -> value (SI).
        """
        for k in parameters:
            if k not in self.vars or self.vars[k].causality != "parameter":
                raise UserError(f"{self.name}: parameter {k!r} is unknown; allowed: "
                                + ", ".join(n for n, v in self.vars.items()
                                            if v.causality == "parameter"))
        self.parameters = dict(parameters)
        per = self.parameters.get("period")
        if per is None and "period" in self.vars and self.vars["period"].start is not None:
            per = self.vars["period"].start
        if per is not None:
            self.period = float(per)
            if getattr(self, "_ctx", None) is not None:
                self._ctx.h = self.period

    @property
    def _fmu(self):
        # the fmpy object once reset() instantiated it (tests poke at it)
        return self._inst.fmu if self._inst is not None else None

    @property
    def instance(self):
        """The fmu_instance.FMUInstance (None before the first reset)."""
        return self._inst

    def log_text(self):
        """The FMU's last messages (one a line)."""
        return self._inst.log_text(last=50) if self._inst is not None else ""

    def _call(self, what, fn):
        try:
            return fn()
        except FMUError as exc:
            err = FMUError(f"{self.name}: {exc.args[0]}")
            err.log = exc.log
            raise err from None
        except Exception as exc:
            raise FMUError(f"{self.name}: {what} failed ({exc})", log=self.log_text()) from None

    def reset(self):
        """Instantiate (first call) or fmiReset, set ``parameters``, initialise at t = 0."""
        self._disarm()               # the instance may be freed below (fmiReset of a Fatal one)
        if self._inst is None:
            try:
                self._inst = open_fmu(self.path, "cs", self._instance_name,
                                      model_description=self.model_description, logging_on=True)
            except FMUError as exc:      # carries the slave's log (fmu_instance)
                err = FMUError(f"{self.name}: {exc.args[0]}")
                err.log = exc.log
                raise err from None
        else:
            self._call("reset", self._inst.reset)
        self._inst.clear_log()       # an error's text is this run's messages only
        self._call("initialise", lambda: self._inst.initialize(0.0, None, self.parameters))
        for i in range(len(self._out_buf)):       # NaN until the first step
            self._out[i] = math.nan
        self._bind()

    def _bind(self):
        """Arguments of the three hot-path calls for this instantiation."""
        inst = self._inst
        raw = inst.raw_functions()
        comp = inst.component
        in_vr, out_vr = ctypes.addressof(self._in_vr), ctypes.addressof(self._out_vr)
        in_buf = ctypes.addressof(self._in_buf) + ctypes.sizeof(ctypes.c_double)   # after t
        out_buf = ctypes.addressof(self._out_buf)
        self._raw = (raw["set"], raw["step"], raw["get"], comp, in_vr, out_vr, in_buf, out_buf,
                     [ctypes.addressof(f) for f in self._flags])
        fns = trampoline.functions() if self.fast else None
        if fns is not None:
            tramp = fns[1]
            vp = lambda f: ctypes.cast(f, ctypes.c_void_p).value      # noqa: E731
            self._ctx = trampoline.CtrlCtx(
                vp(raw["set"]), vp(raw["step"]), vp(raw["get"]), comp, in_vr, out_vr,
                ctypes.addressof(self._in_buf), out_buf, len(self._in_buf) - 1,
                len(self._out_buf), self.period, self.fmi_version == 3)
            self.step = self._fast_step(tramp, ctypes.addressof(self._ctx))
        else:
            self._ctx = None
            self.__dict__.pop("step", None)      # the Python-level three calls
        self._rec = None                         # a reset ends any recording

    def _disarm(self):
        """Make the current trampoline context call no FMU function any more (its instance is
        being closed or reset): a ``step`` kept from before then raises FMUError instead of
        calling a freed instance through a freed context."""
        c = self._ctx
        if c is not None:
            c.comp = None
            c.rec = None
            c.rec_left = 0

    def _fast_step(self, call, ctx):
        """``step`` through the trampoline: one ctypes call per sample."""
        out = self._out
        fail = self._fail_code

        b = self._in

        def step(t, x, y, phi, v, omega, ref):
            # stores into the buffer: a ctypes double argument costs ~0.12 us, a store ~0.03
            b[0] = t; b[1] = x; b[2] = y; b[3] = phi; b[4] = v; b[5] = omega
            b[6] = ref.x; b[7] = ref.y; b[8] = ref.phi; b[9] = ref.v; b[10] = ref.omega
            b[11] = ref.dv; b[12] = ref.domega
            st = call(ctx)
            if st:
                fail(st, t)
            return out[0], out[1]
        step.__doc__ = FMUController.step.__doc__
        step.context = self._ctx      # kept alive with the function (ctx is only its address)
        return step

    def failure(self, code, t):
        """Raise the FMUError of a failed sample at t (s) whose trampoline code is `code`, as
        ``step`` raises it (for a loop that stepped the controller from C)."""
        self._fail_code(code, t)

    def _fail_code(self, code, t):
        if code == trampoline.CLOSED:
            raise FMUError(f"{self.name}: step at t = {t!r} through a step function kept from "
                           "before close() or reset() (or a reset that failed); call reset() "
                           "and use the controller's current step")
        if code == trampoline.TERMINATE:
            raise FMUError(f"{self.name}: the FMU requested termination at t = {t!r}",
                           log=self.log_text())
        self._fail(*trampoline.call_name(code, self.fmi_version), t)

    def set_parameters(self, **values):
        """Set tunable parameters during a run (between steps), e.g. ``set_parameters(ke1=2.0)``
        or a vector element ``set_parameters(**{"K1[1]": 10.0})``. They apply from the next
        step on; ``parameters`` (the values set at every reset) is not changed. A value out of
        range raises FMUError with the slave's message (the native FMU refuses it by the
        setter's own status; a pythonfmu FMU logs it); the instance is then in the error
        state until the next ``reset()``."""
        for k in values:
            var = self.vars.get(k)
            if var is None or var.causality != "parameter" or var.variability != "tunable":
                raise UserError(f"{self.name}: {k!r} is not a tunable parameter; tunable: "
                                + ", ".join(n for n, v in self.vars.items()
                                            if v.causality == "parameter" and v.variability == "tunable"))
        if self._inst is None:
            raise UserError(f"{self.name}: set_parameters before reset(); call reset() first")
        vrs = [self.vars[k].valueReference for k in values]
        n = self._inst.n_messages
        self._call("set tunable parameters",
                   lambda: self._inst.set_real(vrs, [float(x) for x in values.values()]))
        # pythonfmu's setReal returns OK after logging a refusal: report it here
        new = [m for m in self._inst.messages_since(n) if m.startswith("[ERROR]")]
        if new:
            raise FMUError(f"{self.name}: set_parameters refused", log="\n".join(new))

    # -- the hot path ------------------------------------------------------------------------
    def step(self, t, x, y, phi, v, omega, ref):
        """One sample: (tau_R, tau_L) in N.m from the measurement and the reference at t (s)."""
        b = self._in           # b[0] is the time slot of the trampoline
        b[1] = x; b[2] = y; b[3] = phi; b[4] = v; b[5] = omega
        b[6] = ref.x; b[7] = ref.y; b[8] = ref.phi; b[9] = ref.v; b[10] = ref.omega
        b[11] = ref.dv; b[12] = ref.domega
        set_in, do_step, get_out, comp, in_vr, out_vr, in_buf, out_buf, fl = self._raw
        st = trampoline.sample(set_in, do_step, get_out, comp, self.fmi_version == 3, in_vr, 12,
                               in_buf, out_vr, len(self._out_buf), out_buf, t, self.period, fl)
        if st:
            self._fail_code(st, t)
        o = self._out
        return o[0], o[1]

    def _fail(self, what, status, t):
        label = STATUS_LABELS.get(status, f"status {status}")
        raise FMUError(f"{self.name}: {what} at t = {t!r} returned {label}", log=self.log_text())

    def outputs_now(self):
        """All outputs of the last step (list of float, ``outputs`` order; SI)."""
        return list(self._out)

    def diagnostics(self):
        """{diagnostic: value of the last step} (NaN before the first step)."""
        return self._diag_dict(self._out)

    def start_recording(self, n_steps):
        """Record the outputs of each of the next ``n_steps`` samples into an array, from C.

        The loop (``loop.LoopEngine.run`` with ``record_diagnostics``) calls this instead of
        ``diagnostics()`` after every step: building a dict of 20 diagnostics costs 1.0 us a
        step, as much as the native AFNTSMDC sample, while the trampoline's copy is free.

        Parameters
        ----------
        n_steps : int
            samples to record (later samples are not recorded).

        Returns
        -------
        bool
            False when there is no trampoline (no gcc, or ``fast=False``): use diagnostics().
        """
        if self._ctx is None:
            return False
        n = max(int(n_steps), 0)
        self._rec = np.empty((n, len(self._out_buf)))
        self._rec_n = n
        self._ctx.rec = self._rec.ctypes.data
        self._ctx.rec_left = n
        return True

    def recorded(self, rows):
        """Stop recording; {diagnostic: array} of the first ``rows`` recorded samples.

        Parameters
        ----------
        rows : int
            samples wanted (at most those recorded since ``start_recording``).

        Returns
        -------
        dict
            {name in ``outputs[2:]``: float64 array (rows,)}, the values ``diagnostics()``
            returned after each of those samples.
        """
        rec = getattr(self, "_rec", None)
        if rec is None:
            return {}
        done = self._rec_n
        if self._ctx is not None:
            done -= self._ctx.rec_left
            self._ctx.rec_left = 0
            self._ctx.rec = None
        self._rec = None
        rows = max(0, min(int(rows), done))
        return {name: rec[:rows, 2 + k] for k, name in enumerate(self._diag_names)}

    @staticmethod
    def _dict_maker(names, first):
        """A function out -> {names[k]: out[first + k]}: a dict display costs 0.4 us a call
        for six values, dict(zip(...)) 1.0 us (the loop calls it at every step)."""
        items = ", ".join(f"{n!r}: o[{first + k}]" for k, n in enumerate(names))
        return eval(f"lambda o: {{{items}}}")      # noqa: S307 - names are repr()-quoted

    # -- life cycle ----------------------------------------------------------------------------
    def close(self):
        """Terminate and free the instance (reset() instantiates anew)."""
        self._disarm()
        self._raw = self._ctx = self._rec = None
        self.__dict__.pop("step", None)
        if self._inst is not None:
            if self._inst.alive:
                try:
                    self._inst.terminate()
                except Exception:
                    pass
            self._inst.close()
            self._inst = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
