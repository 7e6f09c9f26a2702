"""``AnalysisResult``, what ``nc.analyze()`` returns: the numbers of analysis.json, the loops
and cascades as python-control systems, their margins, ``to_pandas()`` and ``plot()``.

A module of its own that imports neither python-control nor matplotlib (the systems it holds
are made by ``analysis.pipeline``; ``plot`` loads the figures' module when it draws), so
``help(nc)`` and ``nc.AnalysisResult?`` load no plotting library."""

from __future__ import annotations

import copy
from dataclasses import dataclass

from ..core.errors import UserError
from ..core.frames import require_pandas

__all__ = ["AnalysisResult"]


@dataclass(repr=False)
class AnalysisResult:
    """The whole analysis of ``nc.analyze()``: numbers, python-control systems, figures.

    Attributes
    ----------
    data : dict
        Every number, JSON-able (what analysis.json holds; see ``to_dict``).
    plants : dict
        {case: {trim: ``plant_models`` dict}}: the FMU's trim and linearisation (``"full"``,
        ``"velocity"``: control.StateSpace).
    inner_loops : dict
        {case: {trim: {model: InnerLoop}}}, model "continuous", "sampled", "sampled_delay",
        "sampled_lag" (InnerLoop: G, K, L, S, T as control.StateSpace, ``channels``).
    cascades : dict
        {case: {"CKC" | "RSMKC_sat": {"continuous" | "sampled": Cascade}}}.
    validation : dict or None
        The nonlinear co-simulation checks' time series (None: ``validate=False``).

    Raises
    ------
    UserError
        ``margins(channel)`` of an unknown channel or case.

    Examples
    --------
    ``nc.analyze()`` returns one; see its Examples.

    >>> nc.AnalysisResult.__name__
    'AnalysisResult'
    """
    data: dict
    plants: dict
    inner_loops: dict
    cascades: dict
    validation: dict | None = None

    def __repr__(self):
        L = self.data["inner_loop"]
        n_models = len(next(iter(next(iter(L.values())).values())))
        ch = L["nominal"]["circle"]["sampled"]["channels"]
        pm = ", ".join(f"{c} {'n/a' if m['pm_deg'] is None else format(m['pm_deg'], '.1f')} deg"
                       for c, m in ch.items())
        return (f"AnalysisResult({len(L)} cases x {len(L['nominal'])} trims x {n_models} loop models; "
                f"sampled nominal circle: PM {pm})")

    def to_dict(self):
        """What analysis.json holds (a deep copy; ``write_analysis`` adds the figure list).

        Returns
        -------
        dict
            JSON-able numbers and None only (units as ``loop_metrics``, ``cascade_metrics``).
        """
        return copy.deepcopy(self.data)

    def _pick(self, name, value, allowed):
        if value not in allowed:
            raise UserError(f"{name} = {value!r} is unknown; allowed: {', '.join(map(str, allowed))}")
        return value

    def loop(self, channel="v", case="nominal", trim="circle", model="sampled", closed=False):
        """One inner loop as a python-control system.

        Parameters
        ----------
        channel : {"v", "omega"} or None
            A channel's loop-at-a-time transfer (SISO) or the MIMO loop (None).
        case : {"nominal", "payload"}
        trim : {"circle", "straight"}
        model : {"continuous", "sampled", "sampled_delay", "sampled_lag"}
        closed : bool
            The closed loop T instead of the loop transfer L.

        Returns
        -------
        control.StateSpace
        """
        lp = self.inner_loops[self._pick("case", case, self.inner_loops)]
        lp = lp[self._pick("trim", trim, lp)]
        lp = lp[self._pick("model", model, lp)]
        if channel is None:
            return lp.T if closed else lp.L
        i = ("v", "omega").index(self._pick("channel", channel, ("v", "omega")))
        return lp.T[i, i] if closed else lp.channels[channel]

    def margins(self, channel="v", case="nominal", trim="circle", model="sampled"):
        """Margins and bandwidth of one channel (the numbers of analysis.json).

        Returns
        -------
        dict
            pm_deg, w_gc, gm, gm_db, w_pc, gm_lower, gm_lower_db, w_pc_lower, delay_margin_s,
            ms, bandwidth (rad/s, of the closed loop T_ii), step (control.step_info); floats
            or None (see ``loop_margins``).
        """
        L = self.data["inner_loop"]
        d = L[self._pick("case", case, L)]
        d = d[self._pick("trim", trim, d)]
        d = d[self._pick("model", model, d)]
        return copy.deepcopy(d["channels"][self._pick("channel", channel, ("v", "omega"))])

    def to_pandas(self):
        """The inner loops' margins and bandwidths as one long DataFrame.

        Returns
        -------
        pandas.DataFrame
            One row per (case, trim, model, channel), columns pm_deg, w_gc (rad/s), gm,
            gm_db, w_pc, gm_lower, gm_lower_db, w_pc_lower, delay_margin_s (s), ms,
            bandwidth (rad/s), settling_time_s, overshoot_pct, stable.
        """
        pd = require_pandas("AnalysisResult.to_pandas")
        rows = []
        for case, by_trim in self.data["inner_loop"].items():
            for trim_, by_model in by_trim.items():
                for model, m in by_model.items():
                    for ch, c in m["channels"].items():
                        st = c.get("step") or {}
                        rows.append({"case": case, "trim": trim_, "model": model, "channel": ch,
                                     **{k: v for k, v in c.items() if k != "step"},
                                     "settling_time_s": st.get("SettlingTime"),
                                     "overshoot_pct": st.get("Overshoot"), "stable": m["stable"]})
        return pd.DataFrame(rows)

    def plot(self, kind="bode", **kwargs):
        """One of the analysis figures.

        Parameters
        ----------
        kind : {"bode", "nyquist", "singular_values", "step", "sweep", "cascade_decay"}
            bode: the loop transfers of ``channel`` ("v" or "omega") with crossover and margins
            marked; nyquist (``zoom=True``: near -1); singular_values of ``case``'s MIMO loop;
            step: the closed-loop steps; sweep: the mass / inertia sweep; cascade_decay: CKC's
            decay against the cascade (needs ``validate=True``).
        **kwargs
            The kind's options (``analysis.loop_figures``).

        Returns
        -------
        control.ControlPlot
        """
        from .loop_figures import KINDS  # python-control and matplotlib: only when a figure is drawn
        draw = KINDS.get(kind)
        if draw is None:
            raise UserError(f"kind = {kind!r} is unknown; allowed: {', '.join(KINDS)}")
        cp = draw(self, **kwargs)
        if cp is None:
            raise UserError(f"kind = {kind!r} needs the co-simulation checks: nc.analyze(validate=True)")
        return cp
