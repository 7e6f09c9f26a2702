"""Sweep summary: statistics per controller over the recorded rows (summary.json), the same
as tables (summary.md) and the figures (metric_distributions.png, metric_vs_parameter.png).

    summ = summarize(cfg, rows, run_info)
    files = write_summary(Path("out/sweep"), cfg, summ, rows)

Statistics are over the runs with status ok: median and 95th percentile (linear
interpolation) and worst (largest) value; a settling time not reached counts as +inf.
`explained_by`: the drawn parameter with the largest |Spearman rank correlation| with each
metric (numpy only).
"""

from __future__ import annotations

import math
import re
import sys

import numpy as np

from ..core.frames import use_file_backend
from ..core.io import atomic_savefig, atomic_write_json, atomic_write_text, json_safe
from ..core.signals import raise_if_interrupted
from ..laws.metrics import METRIC_UNITS, METRICS, settling_block
from ..scenario.files import scenario_from_dict

__all__ = ["summarize", "write_summary", "spearman"]


def _quantile(sorted_vals, q):
    """Linear-interpolated quantile of sorted values that may contain +inf."""
    n = len(sorted_vals)
    pos = q * (n - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    a, b = sorted_vals[lo], sorted_vals[hi]
    f = pos - lo
    if f == 0.0 or a == b:
        return a
    if math.isinf(b):
        return math.inf
    return a + f * (b - a)


def _ranks(x):
    """Average ranks (ties share their mean rank)."""
    x = np.asarray(x, dtype=float)
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x))
    xs = x[order]
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and xs[j + 1] == xs[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j)
        i = j + 1
    return ranks


def _corr(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    a, b = a - a.mean(), b - b.mean()
    return float(np.dot(a, b) / math.sqrt(np.dot(a, a) * np.dot(b, b)))


def spearman(a, b):
    """Spearman rank correlation of two equally long sequences (None if one is constant or n < 3)."""
    return _corr(_ranks(a), _ranks(b))


def _metric_value(r, m):
    v = r.get(m)
    if v is None and m.endswith("settling_time") and r["status"] == "ok":
        return math.inf          # not settled within the window: worse than any settling time
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def summarize(cfg, rows, run_info=None):
    """The summary.json document from the (sorted, de-duplicated) result rows."""
    sc = scenario_from_dict(cfg.base)
    numeric = [k for k in cfg.keys
               if any(isinstance(r.get(k), (int, float)) and not isinstance(r.get(k), bool) for r in rows)]
    per = {}
    explained = {m: {} for m in METRICS}
    for c in cfg.controllers:
        rc = [r for r in rows if r["controller"] == c]
        ok = [r for r in rc if r["status"] == "ok"]
        reasons = {}
        for r in rc:
            if r["status"] != "ok":
                key = re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "#", r["reason"] or "failed")[:160]
                reasons[key] = reasons.get(key, 0) + 1
        block = {"runs": len(rc), "ok": len(ok), "failed": len(rc) - len(ok),
                 "failure_rate": (len(rc) - len(ok)) / len(rc) if rc else None,
                 "failure_reasons": dict(sorted(reasons.items(), key=lambda kv: -kv[1])[:10]),
                 "metrics": {}}
        for m in METRICS:
            vals = sorted(v for v in (_metric_value(r, m) for r in ok) if v is not None)
            st = {"n": len(vals), "median": None, "p95": None, "worst": None}
            if m.endswith("settling_time"):
                st["not_settled"] = sum(1 for v in vals if math.isinf(v))
            if vals:
                st["median"], st["p95"], st["worst"] = (_quantile(vals, 0.5), _quantile(vals, 0.95),
                                                        vals[-1])
            block["metrics"][m] = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                                   for k, v in st.items()}
            # the parameter that explains this metric best (|Spearman| over the ok runs)
            best = None
            corr = {}
            for k in numeric:
                pairs = [(r[k], _metric_value(r, m)) for r in ok
                         if isinstance(r.get(k), (int, float)) and _metric_value(r, m) is not None]
                if len(pairs) < 3:
                    continue
                xs, ys = zip(*pairs)
                rho = spearman(xs, ys)
                if rho is None:
                    continue
                fin = [(x, y) for x, y in pairs if math.isfinite(y)]
                pr = _corr(*zip(*fin)) if len(fin) >= 3 else None
                corr[k] = {"spearman": rho, "pearson": pr}
                if best is None or abs(rho) > abs(corr[best]["spearman"]):
                    best = k
            if best is not None:
                explained[m][c] = {"parameter": best, **corr[best], "all": corr}
        per[c] = block
    units = {k: d.si_unit for k, _, d in cfg.distributions}
    return {"schema": 1, "config": cfg.source, "samples": cfg.samples, "seed": cfg.seed,
            "controllers": list(cfg.controllers),
            "parameters": {k: {**d.describe()} for k, _, d in cfg.distributions},
            "parameter_units_in_results": units,
            "metric_units": dict(METRIC_UNITS),
            "statistics": "over the runs with status ok: median and p95 (linear interpolation), "
                          "worst = largest value; a settling time that is not reached counts as "
                          "+infinity (null in JSON, counted in not_settled)",
            "settling": settling_block(sc.bands(), {"base": sc.settling_reference()}),
            "window": list(sc.metrics_window() or (0.0, sc.duration)),
            # RMS may be over the whole run (rms_over = "run", the paper's Table 4 reading)
            "metric_windows": {"rms": list(sc.rms_window() or (0.0, sc.duration)),
                               "max": list(sc.metrics_window() or (0.0, sc.duration)),
                               "settling_time": list(sc.metrics_window() or (0.0, sc.duration))},
            "rows": len(rows),
            "per_controller": per, "explained_by": explained,
            "run": run_info or {}}


def _cell(v, m):
    if v is None:
        return "-"
    u = METRIC_UNITS[m]
    if u == "m":
        return f"{100 * v:.3f}"
    return f"{v:.4g}"


def write_summary(out, cfg, summ, rows, figures=True):
    """summary.json, summary.md and the figures (atomic writes); returns their paths."""
    files = []
    figs = []
    try:
        figs = _figures(out, cfg, summ, rows) if figures else []
    except Exception as exc:  # noqa: BLE001 - a plotting problem must not lose the summary
        # but a Ctrl-C that broke matplotlib's import (it surfaces as an ImportError) is the
        # interruption, not a set without figures
        raise_if_interrupted()
        print(f"sweep: figures not written: {type(exc).__name__}: {exc}", file=sys.stderr)
    summ["figures"] = [p.name for p in figs]
    files.append(atomic_write_json(out / "summary.json", json_safe(summ)))
    lines = ["# Sweep summary", "",
             f"Config `{cfg.source}`, {cfg.samples} samples, master seed {cfg.seed}, "
             f"controllers {', '.join(cfg.controllers)}; {summ['rows']} runs recorded in `results.csv`.", ""]
    if cfg.distributions:
        lines += ["| parameter | distribution | unit |", "|---|---|---|"]
        for k, _, d in cfg.distributions:
            ps = ", ".join(f"{a} = {b}" for a, b in d.params.items())
            lines.append(f"| `{k}` | {d.kind}({ps}) | {d.unit}"
                         + (f" (results in {d.si_unit})" if d.si_unit and d.si_unit != d.unit else "") + " |")
        lines.append("")
    lines += ["## Failures", "", "| controller | runs | failed | failure rate | most frequent reason |",
              "|---|---|---|---|---|"]
    for c in cfg.controllers:
        b = summ["per_controller"][c]
        rate = "-" if b["failure_rate"] is None else f"{100 * b['failure_rate']:.1f} %"
        top = next(iter(b["failure_reasons"]), "")
        lines.append(f"| {c} | {b['runs']} | {b['failed']} | {rate} | {top.replace('|', '/')} |")
    lines += ["", "## Metrics (runs with status ok)", "",
              "x_e, y_e in cm; phi_e in rad; settling times in s; torques in N.m. "
              "p95 = 95th percentile, worst = largest value; `inf` = not settled "
              "(the settling definition is below).", "",
              "| metric | controller | median | p95 | worst | n | best explained by (Spearman) |",
              "|---|---|---|---|---|---|---|"]
    for m in METRICS:
        unit = "cm" if METRIC_UNITS[m] == "m" else METRIC_UNITS[m]
        for c in cfg.controllers:
            st = summ["per_controller"][c]["metrics"][m]
            cells = []
            for k in ("median", "p95", "worst"):
                v = st[k]
                if v is None and st.get("not_settled") and st["n"]:
                    cells.append("inf")
                else:
                    cells.append(_cell(v, m))
            ex = summ["explained_by"][m].get(c)
            exs = f"`{ex['parameter']}` ({ex['spearman']:+.2f})" if ex else "-"
            lines.append(f"| {m} [{unit}] | {c} | {' | '.join(cells)} | {st['n']} | {exs} |")
    lines += ["", "## Settling time", "", summ["settling"]["definition"], "",
              "Bands: " + ", ".join(f"{k} {v:g} {summ['settling']['band_units'][k]}"
                                    for k, v in summ["settling"]["band"].items()), ""]
    if figs:
        lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figs] + [""]
    run = summ.get("run") or {}
    if run.get("runs"):
        lines += [f"This call: {run['runs']} runs ({run['failed_runs']} failed) in "
                  f"{run['elapsed_s']:.1f} s on {run['executor']} ({run['runs_per_s']} runs/s).", ""]
    files.append(atomic_write_text(out / "summary.md", "\n".join(lines)))
    return files + figs


def distributions_figure(cfg, rows):
    """Box plots of every metric per controller over the runs with status ok.

    Parameters
    ----------
    cfg : SweepConfig
    rows : list of dict
        results.csv's rows (``read_results``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt
    ctrls = cfg.controllers
    ncol = 3
    nrow = int(math.ceil(len(METRICS) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 2.8 * nrow), squeeze=False)
    for ax, m in zip(axes.flat, METRICS):
        data = []
        for c in ctrls:
            v = [_metric_value(r, m) for r in rows if r["controller"] == c and r["status"] == "ok"]
            v = [x for x in v if x is not None and math.isfinite(x)]
            if METRIC_UNITS[m] == "m":
                v = [100 * x for x in v]
            data.append(v if v else [np.nan])
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(ctrls) + 1), ctrls, fontsize=7)
        unit = "cm" if METRIC_UNITS[m] == "m" else METRIC_UNITS[m]
        ax.set_title(f"{m} [{unit}]", fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(METRICS):]:
        ax.axis("off")
    fig.suptitle(f"Metric distributions over {cfg.samples} samples (runs with status ok)")
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.04, top=0.94, wspace=0.25, hspace=0.45)
    return fig


def parameter_figure(cfg, summ, rows):
    """The headline metrics against the parameter that explains them best (Spearman), or
    None when the config draws no parameter.

    Parameters
    ----------
    cfg : SweepConfig
    summ : dict
        summary.json's content (``summarize``).
    rows : list of dict
        results.csv's rows.

    Returns
    -------
    matplotlib.figure.Figure or None
    """
    if not cfg.distributions:
        return None
    import matplotlib.pyplot as plt
    ctrls = cfg.controllers
    fig, axes = plt.subplots(1, len(cfg.headline), figsize=(4.5 * len(cfg.headline), 3.8),
                             squeeze=False)
    for ax, m in zip(axes.flat, cfg.headline):
        ex = summ["explained_by"][m]
        score = {}
        for c, e in ex.items():
            for k, v in e["all"].items():
                score.setdefault(k, []).append(abs(v["spearman"]))
        if not score:
            ax.set_title(f"{m}: no numeric parameter varies")
            continue
        best = max(score, key=lambda k: np.mean(score[k]))
        unit = "cm" if METRIC_UNITS[m] == "m" else METRIC_UNITS[m]
        f = 100.0 if METRIC_UNITS[m] == "m" else 1.0
        for c in ctrls:
            pts = [(r[best], _metric_value(r, m)) for r in rows
                   if r["controller"] == c and r["status"] == "ok"
                   and isinstance(r.get(best), (int, float)) and _metric_value(r, m) is not None
                   and math.isfinite(_metric_value(r, m))]
            if pts:
                xs, ys = zip(*pts)
                rho = ex.get(c, {}).get("all", {}).get(best, {}).get("spearman")
                lab = c + (f" (rho {rho:+.2f})" if rho is not None else "")
                ax.scatter(xs, [f * y for y in ys], s=10, alpha=0.7, label=lab)
        su = summ["parameter_units_in_results"].get(best) or ""
        ax.set_xlabel(f"{best} [{su}]" if su else best)
        ax.set_ylabel(f"{m} [{unit}]")
        ax.set_title(f"{m} vs {best}", fontsize=9)
        ax.legend(fontsize=7)
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.14, top=0.92, wspace=0.3)
    return fig


def _figures(out, cfg, summ, rows):
    use_file_backend()             # files only: Agg, unless a notebook draws
    import matplotlib.pyplot as plt
    figs = []
    for name, fig in (("metric_distributions.png", distributions_figure(cfg, rows)),
                      ("metric_vs_parameter.png", parameter_figure(cfg, summ, rows))):
        if fig is None:
            continue
        figs.append(atomic_savefig(fig, out / name, dpi=80 if name.startswith("metric_d") else 90))
        plt.close(fig)
    return figs
