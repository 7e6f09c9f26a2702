"""pythonfmu slave of an exported nwmr-cosim controller or reference trajectory.

This file is a template: nwmr_cosim.export.fmus replaces the two markers below (the private
package name and the JSON configuration) and ships the result as the FMU's slave module,
next to a private copy of the nwmr_cosim modules it needs. The FMU therefore needs Python and
numpy, never nwmr_cosim itself.

Semantics (FMI 2.0 co-simulation, a sampled component):
* controller: doStep(t_n, h) reads the inputs (plant outputs and reference at t_n), calls the
  controller once (one sample) and afterwards the outputs hold the torques u_n to be applied
  over [t_n, t_n + h]. Outputs do not depend algebraically on the inputs (no direct
  feedthrough); before the first doStep they are 0.
* reference: the outputs are the reference sample at the FMU's current time: sample(t_start)
  in Initialization Mode (from the parameters set so far) and after it, sample(t_n + h) after doStep(t_n, h), with t_n + h snapped to the
  grid t_start + k * time_grid when it is within 1e-9 grid steps of it (time_grid = 0: off).
* disturbance: the same, with outputs F_d, T_d (disturbance_source.DisturbanceSource).

No Python exception leaves an FMI call (pythonfmu 0.7's C++ layer turns one into fmi2Fatal,
and some C hosts crash on it): every entry point catches, logs with status Error and marks
the instance failed; get/set of an unknown value reference logs and returns NaN/ignores, and
the next doStep returns False (fmi2Discard/Error in the host) so the master stops.
"""
import json
import math
import sys
import traceback

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.variables import Integer, Real

PKG = "__NWMR_PKG__"
CONFIG = json.loads(r'''__NWMR_CONFIG__''')


class _Ref:
    """The reference sample the controllers read (same fields as nwmr_cosim RefSample)."""
    __slots__ = ("t", "x", "y", "phi", "v", "omega", "dv", "domega")


def _import(modname):
    __import__(modname)
    return sys.modules[modname]


class NWMRSlave(Fmi2Slave):

    author = "nwmr-cosim"
    description = CONFIG["description"]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = CONFIG["model_identifier"]
        de = CONFIG["default_experiment"]
        self.default_experiment = DefaultExperiment(start_time=de["start"], stop_time=de["stop"],
                                                    step_size=de["step"])
        self._failed = None
        self._in_init = False
        self._obj = None
        self._time = 0.0
        self._t0 = 0.0
        self._values = {}          # name -> current value of every variable
        self._kinds = {}
        kind = CONFIG["kind"]
        for spec in CONFIG["variables"]:
            name, caus, start = spec["name"], spec["causality"], spec["start"]
            typ = Integer if spec.get("type") == "Integer" else Real
            self._values[name] = start if start is not None else 0.0
            if caus == "parameter":
                tunable = spec.get("variability") == "tunable"
                var = typ(name, causality=Fmi2Causality.parameter,
                          variability=Fmi2Variability.tunable if tunable else Fmi2Variability.fixed,
                          initial=Fmi2Initial.exact,
                          start=start, description=spec.get("description"),
                          getter=self._getter(name), setter=self._setter(name))
            elif caus == "input":
                var = typ(name, causality=Fmi2Causality.input,
                          variability=Fmi2Variability.continuous, start=start,
                          description=spec.get("description"),
                          getter=self._getter(name), setter=self._setter(name))
            else:
                var = typ(name, causality=Fmi2Causality.output,
                          variability=Fmi2Variability.discrete if kind == "controller"
                          else Fmi2Variability.continuous,
                          initial=Fmi2Initial.exact if kind == "controller" else Fmi2Initial.calculated,
                          start=start if kind == "controller" else None,
                          description=spec.get("description"), getter=self._getter(name))
            self._kinds[name] = "tunable" if caus == "parameter" and spec.get("variability") == "tunable" else caus
            self.register_variable(var, nested=False)

    # -- variable access ---------------------------------------------------------------------
    def _getter(self, name):
        return lambda: self._values[name]

    def _setter(self, name):
        def setter(value):
            self._values[name] = value
        return setter

    def _fail(self, where, exc=None):
        msg = f"{CONFIG['model_identifier']}: {where}"
        if exc is not None:
            msg += f": {type(exc).__name__}: {exc}"
            # a range check's own message says everything; anything else gets its traceback
            if type(exc).__name__ not in ("UserError", "ValueError"):
                tb = traceback.format_exc(limit=3)
                if tb and not tb.startswith("NoneType"):
                    msg += " | " + " ".join(tb.split())
        if self._failed is None:
            self._failed = msg
        try:
            self.log(msg, Fmi2Status.error)
        except Exception:
            pass

    def get_real(self, vrs):
        if self._obj is None and self._in_init and CONFIG["kind"] != "controller":
            self._preview()
        out = []
        for vr in vrs:
            try:
                out.append(float(self.vars[vr].getter()))
            except Exception as exc:
                self._fail(f"getReal: value reference {vr!r} is not a Real of this FMU", exc)
                out.append(math.nan)
        return out

    def get_integer(self, vrs):
        out = []
        for vr in vrs:
            try:
                out.append(int(self.vars[vr].getter()))
            except Exception as exc:
                self._fail(f"getInteger: value reference {vr!r} is not an Integer of this FMU", exc)
                out.append(0)
        return out

    def _set(self, what, vrs, values, typ):
        try:
            tuned = {}
            for vr, value in zip(vrs, values):
                var = self.vars.get(vr)
                if var is None or not isinstance(var, typ) or var.setter is None:
                    self._fail(f"{what}: value reference {vr!r} is not a settable {typ.__name__} of this FMU")
                    continue
                kind = self._kinds[var.name]
                if self._obj is not None and kind == "parameter":
                    self._fail(f"{what}: parameter {var.name} is fixed; set it before initialisation")
                    continue
                if self._obj is not None and kind == "tunable":
                    tuned.setdefault(var.name, self._values[var.name])
                var.setter(int(value) if typ is Integer else float(value))
            if tuned:
                self._retune(what, tuned)
        except Exception as exc:
            self._fail(what, exc)

    def _retune(self, what, old):
        """Tunable parameters changed after initialisation: rebuild the controller with them,
        its integrators and estimates carried over. A refused value is put back and the
        instance enters the error state (its next doStep fails; fmi2Reset recovers), as after
        any other error: setReal cannot return a status through pythonfmu 0.7."""
        try:
            self._obj = self._obj.retuned(**self._params())
        except Exception as exc:
            self._values.update(old)
            self._fail(f"{what}: {', '.join(old)} refused, previous value kept", exc)

    def set_real(self, vrs, values):
        self._set("setReal", vrs, values, Real)

    def set_integer(self, vrs, values):
        self._set("setInteger", vrs, values, Integer)

    def get_boolean(self, vrs):
        self._fail(f"getBoolean: this FMU has no Boolean variables ({list(vrs)!r})")
        return [False] * len(vrs)

    def get_string(self, vrs):
        self._fail(f"getString: this FMU has no String variables ({list(vrs)!r})")
        return [""] * len(vrs)

    def set_boolean(self, vrs, values):
        self._fail(f"setBoolean: this FMU has no Boolean variables ({list(vrs)!r})")

    def set_string(self, vrs, values):
        self._fail(f"setString: this FMU has no String variables ({list(vrs)!r})")

    # -- lifecycle ---------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        try:
            self._time = float(start_time)
            self._t0 = self._time
        except Exception as exc:
            self._fail("setupExperiment", exc)

    def enter_initialization_mode(self):
        self._in_init = True

    def _preview(self):
        """A source's outputs are 'calculated' during Initialization Mode (FMI 2, 4.2.4): a
        master that reads them there (fmpy's container FMU does, before the components leave
        it) gets sample(t_start) of the parameters set so far, not the start values."""
        try:
            self._write_source(self._time, self._build_source(self._params()))
        except Exception:
            pass            # bad parameters are reported by exitInitializationMode

    def _build_source(self, kw):
        if CONFIG["kind"] == "disturbance":
            mod = _import(PKG + "." + CONFIG["module"])
            return getattr(mod, CONFIG["class"])(**CONFIG["fixed_kwargs"], **kw)
        return _import(PKG + ".laws.trajectories").make_trajectory(CONFIG["name"], **kw)

    def _params(self):
        """Constructor keyword arguments from the parameter variables."""
        kw = {}
        for p in CONFIG["params"]:
            if p["shape"] == "scalar":
                val = self._values[p["vars"][0]]
            elif p["shape"] == "vector":
                val = [self._values[v] for v in p["vars"]]
            elif p["shape"] == "matrix":
                val = [[self._values[v] for v in row] for row in p["vars"]]
            else:   # choice, coded as Integer 0..n-1
                code = int(self._values[p["vars"][0]])
                if not 0 <= code < len(p["choices"]):
                    raise ValueError(f"{p['vars'][0]} = {code} is out of range; allowed: "
                                     + ", ".join(f"{i} ({c})" for i, c in enumerate(p["choices"])))
                val = p["choices"][code]
            kw[p["name"]] = val
        return kw

    def exit_initialization_mode(self):
        self._in_init = False
        if self._failed:
            return
        try:
            kw = self._params()
            if CONFIG["kind"] == "controller":
                mod = _import(PKG + "." + CONFIG["module"])
                self._obj = getattr(mod, CONFIG["class"])(**kw)
                self._obj.reset()
                self._ref = _Ref()
            else:
                self._obj = self._build_source(kw)
                self._write_source(self._time)
        except Exception as exc:
            self._fail("exitInitializationMode: cannot build the "
                       f"{CONFIG['kind']} from its parameters", exc)

    def _grid_time(self, t):
        """t snapped to t_start + k * time_grid when within 1e-9 grid steps of it.

        Masters represent communication points differently (fmpy accumulates t += h,
        libcosim counts integer nanoseconds, the nwmr-cosim master computes t0 + n h): the
        snap makes the reference value at a grid point independent of that arithmetic.
        """
        g = float(self._values.get("time_grid", 0.0) or 0.0)
        if g > 0.0:
            k = round((t - self._t0) / g)
            tg = self._t0 + k * g
            if abs(t - tg) <= 1e-9 * g:
                return tg
        return t

    def _write_source(self, t, obj=None):
        obj = self._obj if obj is None else obj
        v = self._values
        if CONFIG["kind"] == "disturbance":
            v["F_d"], v["T_d"] = obj.sample(t)
            return
        s = obj.sample(t)
        v["x_r"], v["y_r"], v["phi_r"] = s.x, s.y, s.phi
        v["v_r"], v["omega_r"], v["dv_r"], v["domega_r"] = s.v, s.omega, s.dv, s.domega

    def do_step(self, current_time, step_size):
        if self._failed or self._obj is None:
            if not self._failed:
                self._fail("doStep before initialisation")
            return False
        try:
            if CONFIG["kind"] != "controller":
                self._write_source(self._grid_time(current_time + step_size))
                return True
            v = self._values
            period = self._obj.period
            if abs(step_size - period) > 1e-9 * period and not getattr(self, "_warned", False):
                self._warned = True
                self.log(f"communication step {step_size!r} s differs from the controller period "
                         f"{period!r} s: the controller's integrators assume the period",
                         Fmi2Status.warning)
            r = self._ref
            r.t = current_time
            r.x, r.y, r.phi = v["x_r"], v["y_r"], v["phi_r"]
            r.v, r.omega, r.dv, r.domega = v["v_r"], v["omega_r"], v["dv_r"], v["domega_r"]
            tR, tL = self._obj.step(current_time, v["x"], v["y"], v["phi"], v["v"], v["omega"], r)
            tR, tL = float(tR), float(tL)
            if not (math.isfinite(tR) and math.isfinite(tL)):
                self._fail(f"doStep at t = {current_time!r} s: the controller returned "
                           f"non-finite torques ({tR!r}, {tL!r})")
                return False
            v["tau_R"], v["tau_L"] = tR, tL
            for k, d in self._obj.diagnostics().items():
                if k in v:
                    v[k] = float(d)
            return True
        except Exception as exc:
            self._fail(f"doStep at t = {current_time!r} s", exc)
            return False

    def terminate(self):
        pass
