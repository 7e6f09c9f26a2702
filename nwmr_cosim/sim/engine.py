"""The one closed-loop engine: a controller steps a co-simulation plant FMU (FMI 2 or 3).

One iteration per communication point t_n (n = 0..N-1):

    plant outputs y(t_n) -> [stage: sensor model / connection start] -> controller.step(t_n, ...)
    -> finite check -> clip to +/- torque_limit -> plant inputs -> doStep(t_n, h_n) -> y(t_{n+1})

Two couplings (``coupling``):

* ``"gauss-seidel"`` (the project's master): the torque computed from y(t_n) is applied over
  [t_n, t_n + h] in the same step;
* ``"jacobi"`` (fmpy's and libcosim's SSP masters, fmpy's container FMU): every component steps
  with the values exchanged after the previous step, so the plant's step n applies the torque
  computed at step n - 1 (one step of delay); step 0 applies ``initial_command``.

The recorder rows are preallocated by the caller: ``Y`` (N+1 x outputs) holds y(t_n) in row n
(row 0 read before the call with ``read_outputs``), ``U`` (N+1 x 4: tau_R, tau_L, F_d, T_d)
holds in row n what the plant applied over step n (F_d, T_d prefilled by the caller), ``T``
gets t_n. A non-finite or diverged plant state (|x + y + phi + v + omega| >= 1e12), a
non-finite torque, an FMU error status or the FMU's terminate request end the run early.

Speed: the plant's step n (set the inputs from row n of U, doStep, get the outputs into row
n + 1 of Y) is one ctypes call to ``fmi.trampoline.nwmr_plant_step`` (three ctypes calls from
Python when there is no C compiler, ``LoopEngine.fast = False``; the same values), inputs are
read from and outputs written to the recorder rows, so a step allocates nothing but the
controller's own objects.

Examples
--------
>>> from nwmr_cosim.sim.engine import uniform_clock
>>> uniform_clock(3, 0.01)             # t_n (s), h_n (s)
([0.0, 0.01, 0.02, 0.03], [0.01, 0.01, 0.01])
"""

from __future__ import annotations

import ctypes
import operator
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import FMUError, UserError
from ..fmi import trampoline
from ..fmi.instance import open_fmu
from ..fmi.trampoline import TERMINATE, call_name

__all__ = ["LoopEngine", "LoopOutcome", "uniform_clock", "ZeroFirstSample", "COUPLINGS",
           "DIVERGED", "STATE"]

COUPLINGS = ("gauss-seidel", "jacobi")
DIVERGED = 1e12      # |x + y + phi + v + omega| beyond this counts as diverged (as non-finite does)
STATE = ("x", "y", "phi", "v", "omega")
INPUTS = ("tau_R", "tau_L", "F_d", "T_d")


@dataclass
class LoopOutcome:
    """How a run ended.

    Attributes
    ----------
    n_done : int
        rows 0..n_done of the recorder hold valid plant outputs (-1: none).
    fail_time : float or None
        s, where the run ended early.
    reason : str or None
        why (None: ran to the end).
    diagnostics : dict
        {diagnostic name: array (one value per step that reached the plant, 0..rows-1)}, if
        asked for; empty when no step did.
    elapsed : float
        s, wall time of the steps (without turning the recorded diagnostics into columns).
    """
    n_done: int
    fail_time: float | None = None
    reason: str | None = None
    diagnostics: dict = field(default_factory=dict)
    elapsed: float = 0.0


def uniform_clock(n_steps, step, t0=0.0):
    """(times, steps): t_n = t0 + n h (n = 0..N, one rounding per point) and h_n = h."""
    return [t0 + n * step for n in range(n_steps + 1)], [step] * n_steps


class ZeroFirstSample:
    """Stage: the controller's first sample is all zeros (fmpy's SSP connections start at 0.0).
    The reference's first sample is the caller's (pass a zero RefSample in refs[0])."""

    def __call__(self, n, Yv, i, x, y, ph, v, w):
        if n == 0:
            return 0.0, 0.0, 0.0, 0.0, 0.0
        return x, y, ph, v, w


class LoopEngine:
    """The closed loop over one FMU instance (co-simulation).

    Parameters
    ----------
    instance : fmu_instance.FMUInstance
        instantiated co-simulation plant (initialise it before each ``run``).
    input_vrs : sequence of 4 int
        value references of tau_R, tau_L, F_d, T_d.
    output_vrs : sequence of int
        value references of the recorded outputs (the columns of Y).
    state_index : sequence of 5 int
        columns of x, y, phi, v, omega in Y.
    """

    def __init__(self, instance, input_vrs, output_vrs, state_index):
        if len(input_vrs) != 4:
            raise ValueError("input_vrs: tau_R, tau_L, F_d, T_d")
        self.instance = instance
        vrt = ctypes.c_uint32
        self._in_vr = (vrt * 4)(*input_vrs)
        self._out_vr = (vrt * len(output_vrs))(*output_vrs)
        self.n_out = len(output_vrs)
        self.state_index = tuple(state_index)
        self.fast = True          # False: the plant's three calls from Python (fmi/trampoline.py)

    def read_outputs(self, Y, row, t=None):
        """Outputs into row ``row`` of Y (float64, C order); FMUError on an error status."""
        inst = self.instance
        get = inst.raw_functions()["get"]
        base = Y.ctypes.data + row * Y.strides[0]
        no = self.n_out
        if inst.fmi_version == 3:
            st = get(inst.component, ctypes.addressof(self._out_vr), no, base, no)
        else:
            st = get(inst.component, ctypes.addressof(self._out_vr), no, base)
        inst.check("getReal", st, t)

    def run(self, controller, refs, T, Y, U, times, steps, coupling="gauss-seidel", stage=None,
            torque_limit=0.0, record_diagnostics=False, initial_command=(0.0, 0.0), ref_rows=None):
        """Run N = len(steps) steps from the initialised instance; Y[0] must hold y(t_0).

        Parameters
        ----------
        controller : object
            ``step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L)`` (N.m), ``diagnostics()``.
        refs : sequence
            the reference sample passed with each step (len N + 1).
        T, Y, U : numpy arrays
            recorder (see module docstring): T (N+1,), Y (N+1, n_out), U (N+1, 4), float64.
        times, steps : lists of float
            t_n (N + 1 values, s) and h_n (N values, s), e.g. ``uniform_clock(N, h, t0)``.
        coupling : {"gauss-seidel", "jacobi"}
        stage : callable or None
            ``stage(n, Yv, i, x, y, phi, v, omega) -> measurement`` between plant and
            controller (``sensors.SensorModel``, ``ZeroFirstSample``); called at n = N too.
        torque_limit : float
            > 0 clips each torque to +/- torque_limit (N.m).
        record_diagnostics : bool
            record the controller's diagnostics after every step: through
            ``controller.start_recording(N)`` / ``controller.recorded(rows)`` when it has them
            and the first returns True (``FMUController``: its C trampoline copies the outputs
            into an array, no Python per step), else ``controller.diagnostics()`` (a dict).
        initial_command : (float, float)
            Jacobi only: what the plant applies in step 0 (N.m).
        ref_rows : numpy.ndarray or None
            refs as an (N + 1) x 7 float64 array (x, y, phi, v, omega, dv, domega): with it, a
            controller whose step is an FMUController's trampoline step (``step.context``), the
            Gauss-Seidel coupling, no stage and the diagnostics recorded from C (or none), the
            whole loop runs in C (``trampoline.nwmr_loop_run``, issue 29): the same operations
            in the same order, the same results and messages.

        Returns
        -------
        LoopOutcome
        """
        if coupling not in COUPLINGS:
            raise UserError(f"coupling = {coupling!r} is unknown; allowed: {', '.join(COUPLINGS)}")
        recorder = False
        diag_rows = []
        if record_diagnostics:
            start = getattr(controller, "start_recording", None)
            recorder = bool(start(len(steps))) if start is not None else False
        diag = diag_rows.append if record_diagnostics and not recorder else None
        t0 = time.perf_counter()
        try:
            cctx = None
            if ref_rows is not None and stage is None and coupling == "gauss-seidel" \
                    and diag is None and self.fast:
                # the trampoline context the controller's step itself calls: a step that is
                # wrapped or overridden (no .context) keeps the Python loop, which calls it
                cctx = getattr(controller.step, "context", None)
            loop = trampoline.loop_function() if cctx is not None else None
            if loop is not None:
                n_done, fail_t, reason, rows = self._c_steps(loop, controller, cctx, ref_rows, T, Y, U,
                                                             times, steps, torque_limit)
            else:
                n_done, fail_t, reason, rows = self._steps(controller, refs, T, Y, U, times, steps,
                                                           coupling, stage, torque_limit, diag,
                                                           initial_command)
        except BaseException:
            if recorder:              # not left armed: later samples are no run's diagnostics
                controller.recorded(0)
            raise
        elapsed = time.perf_counter() - t0
        diagnostics = {}
        if recorder:
            diagnostics = controller.recorded(rows) if rows else {}
        elif diag_rows:
            diagnostics = _columns(diag_rows)      # one dict per step that reached the plant
        return LoopOutcome(n_done, fail_t, reason, diagnostics, elapsed)

    def _plant_ctx(self, Y, U, times, steps):
        """trampoline.PlantCtx of one run: the recorder rows and the clock (float64 arrays)."""
        for name, a in (("Y", Y), ("U", U), ("times", times), ("steps", steps)):
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError(f"{name}: a C-contiguous float64 array is needed")
        if not Y.flags.writeable:       # the C writes through the address, past the flag
            raise ValueError("Y: a writeable array is needed")
        N = len(steps)          # the C writes rows 1..N of Y and reads rows 0..N-1 of U
        if (Y.ndim != 2 or Y.shape[0] < N + 1 or Y.shape[1] != self.n_out or U.ndim != 2
                or U.shape[0] < N or U.shape[1] != 4 or len(times) < N):
            raise ValueError(f"recorder: Y needs ({N + 1}, {self.n_out}), U ({N}, 4), times "
                             f"{N} values; got Y {Y.shape}, U {U.shape}, {len(times)} times")
        inst = self.instance
        raw = inst.raw_functions()
        vp = lambda f: ctypes.cast(f, ctypes.c_void_p).value      # noqa: E731
        return trampoline.PlantCtx(
            vp(raw["set"]), vp(raw["step"]), vp(raw["get"]), inst.component,
            ctypes.addressof(self._in_vr), ctypes.addressof(self._out_vr), U.ctypes.data,
            times.ctypes.data, steps.ctypes.data, Y.ctypes.data, 4, self.n_out,
            U.strides[0] // 8, Y.strides[0] // 8, 0, inst.fmi_version == 3)

    def _plant_step(self, ctx):
        """f(address of ctx) -> code: the C ``nwmr_plant_step``, or the same three calls made
        from Python when there is no C compiler (the reference path, same values)."""
        fns = trampoline.functions() if self.fast else None
        if fns is not None:
            return fns[0]
        raw = self.instance.raw_functions()
        fns = raw["set"], raw["step"], raw["get"]
        head = (ctx.comp, ctx.v3, ctx.in_vr, 4)
        fl = [ctypes.addressof(ctx) + getattr(trampoline.PlantCtx, k).offset
              for k in ("f0", "f1", "f2", "f3")]

        def step(_):
            n = ctx.n
            ctx.n = n + 1
            t = ctypes.c_double.from_address(ctx.times + 8 * n).value
            h = ctypes.c_double.from_address(ctx.steps + 8 * n).value
            return trampoline.sample(*fns, *head, ctx.u + 8 * ctx.u_stride * n, ctx.out_vr,
                                     ctx.no, ctx.y + 8 * ctx.y_stride * (n + 1), t, h, fl)
        return step

    def _c_steps(self, loop, controller, cctx, ref_rows, T, Y, U, times, steps, torque_limit):
        """``_steps`` of a controller FMU in one C call (``nwmr_loop_run``): the same returns."""
        N = len(steps)
        tn, hn = np.ascontiguousarray(times, float), np.ascontiguousarray(steps, float)
        ref = np.ascontiguousarray(ref_rows, float)
        if ref.shape != (N + 1, 7) or T.dtype != np.float64 or not T.flags.c_contiguous \
                or not T.flags.writeable or len(T) < N + 1:
            raise ValueError(f"ref_rows needs ({N + 1}, 7) and T {N + 1} writeable float64 values")
        ctx = self._plant_ctx(Y, U, tn, hn)
        lctx = trampoline.LoopCtx(ctypes.addressof(ctx), ctypes.addressof(cctx), ref.ctypes.data,
                                  T.ctypes.data, N, *self.state_index, float(torque_limit), 0, 0)
        how = loop(ctypes.addressof(lctx))
        n = lctx.n
        if how == 0:
            return self._last_sample(T, Y, times, None, N)
        t = times[n]
        if how == 1:
            return n - 1, t, f"non-finite or diverged plant state at t = {t:.6g} s", n
        if how == 2:
            return n, t, f"controller returned non-finite torque at t = {t:.6g} s", n
        try:
            if how == 3:
                controller.failure(lctx.code, t)
            if lctx.code == TERMINATE:
                return n, t, f"FMU requested termination at t = {t:.6g} s", n + 1
            self.instance.check(*call_name(lctx.code, self.instance.fmi_version), t)
        except FMUError as exc:      # as the Python loop catches it
            fail_n = n - 1 if how == 3 else n
            return max(fail_n, 0), t, str(exc), fail_n + 1
        raise RuntimeError(f"nwmr_loop_run: code {lctx.code} at step {n} raised no FMUError")

    def _last_sample(self, T, Y, times, stage, N):
        """After N steps: t_N, the final state check and the stage's last sample."""
        i = N * self.n_out
        ix, iy, ip, iv, iw = self.state_index
        Yv = memoryview(Y).cast("B").cast("d")
        t = times[N]
        T[N] = t
        x = Yv[i + ix]; y = Yv[i + iy]; ph = Yv[i + ip]; v = Yv[i + iv]; w = Yv[i + iw]
        if not -DIVERGED < x + y + ph + v + w < DIVERGED:
            return N - 1, t, f"non-finite or diverged plant state at t = {t:.6g} s", N
        if stage is not None:
            stage(N, Yv, i, x, y, ph, v, w)        # the last sample, for the record
        return N, None, None, N

    def _steps(self, controller, refs, T, Y, U, times, steps, coupling, stage, torque_limit,
               append, initial_command):
        """The steps of ``run``: (n_done, fail time, reason, rows), where rows is the number of
        steps whose command reached the plant (their diagnostics are recorded)."""
        inst = self.instance
        ver = inst.fmi_version
        check = inst.check
        no = self.n_out
        ix, iy, ip, iv, iw = self.state_index
        Yv = memoryview(Y).cast("B").cast("d")
        Uv = memoryview(U).cast("B").cast("d")
        Tv = memoryview(T)
        tn, hn = np.ascontiguousarray(times, float), np.ascontiguousarray(steps, float)
        ctx = self._plant_ctx(Y, U, tn, hn)
        pstep = self._plant_step(ctx)
        pctx = ctypes.addressof(ctx)
        ctrl_step = controller.step
        diag = controller.diagnostics if append is not None else None
        jacobi = coupling == "jacobi"
        pR, pL = float(initial_command[0]), float(initial_command[1])
        lim = float(torque_limit)
        LIM = DIVERGED
        N = len(steps)
        fail_n, t = -1, times[0]       # fail_n: the last step whose command went out
        try:
            for n in range(N):
                t = times[n]
                i = n * no
                x = Yv[i + ix]; y = Yv[i + iy]; ph = Yv[i + ip]; v = Yv[i + iv]; w = Yv[i + iw]
                if not -LIM < x + y + ph + v + w < LIM:
                    return n - 1, t, f"non-finite or diverged plant state at t = {t:.6g} s", n
                Tv[n] = t
                if stage is None:
                    tR, tL = ctrl_step(t, x, y, ph, v, w, refs[n])
                else:
                    mx, my, mp, mv, mw = stage(n, Yv, i, x, y, ph, v, w)
                    tR, tL = ctrl_step(t, mx, my, mp, mv, mw, refs[n])
                tR = float(tR); tL = float(tL)
                if not -LIM < tR + tL < LIM:
                    return n, t, f"controller returned non-finite torque at t = {t:.6g} s", n
                if lim > 0.0:
                    tR = lim if tR > lim else (-lim if tR < -lim else tR)
                    tL = lim if tL > lim else (-lim if tL < -lim else tL)
                j = 4 * n
                if jacobi:
                    Uv[j] = pR; Uv[j + 1] = pL
                    pR = tR; pL = tL
                else:
                    Uv[j] = tR; Uv[j + 1] = tL
                if diag is not None:
                    append(diag())
                fail_n = n
                st = pstep(pctx)            # U row n in, doStep(t_n, h_n), Y row n + 1 out
                if st:
                    if st == TERMINATE:
                        return n, t, f"FMU requested termination at t = {t:.6g} s", n + 1
                    check(*call_name(st, ver), t)
        except FMUError as exc:          # t: the step that failed (controller or plant)
            return max(fail_n, 0), t, str(exc), fail_n + 1
        return self._last_sample(T, Y, times, stage, N)


def _columns(rows):
    """[{name: value} per step] -> {name: float64 array} (names of the first row; a name a
    later row lacks is NaN there)."""
    names = list(rows[0])
    if not names:
        return {}
    get = operator.itemgetter(*names)
    try:         # every row has the first row's names (the usual case): one array
        a = np.array([get(d) for d in rows], dtype=float).reshape(len(rows), len(names))
    except (KeyError, TypeError, ValueError):
        k = len(rows)
        return {n: np.fromiter((float(d.get(n, np.nan)) for d in rows), float, k)
                for n in names}
    return {n: a[:, i] for i, n in enumerate(names)}


def plant_loop(path, outputs=STATE, instance_name="plant"):
    """A LoopEngine on a freshly instantiated co-simulation plant FMU (contract names).

    Parameters
    ----------
    path : str
        the plant FMU (FMI 2 or 3) with inputs tau_R, tau_L, F_d, T_d.
    outputs : sequence of str
        recorded outputs (must include x, y, phi, v, omega).
    instance_name : str

    Returns
    -------
    LoopEngine
        ``.instance`` is the FMUInstance (initialise before ``run``, close after).
    """
    inst = open_fmu(path, "cs", instance_name)
    outputs = tuple(outputs)
    try:
        return LoopEngine(inst, [inst.vr(k) for k in INPUTS], [inst.vr(k) for k in outputs],
                          [outputs.index(k) for k in STATE])
    except Exception:
        inst.close()
        raise
