"""Figures of `paper` (figures.py, plots_sliding.py): every file a complete PNG of its stated size,
the inputs and sliding-variable figures drawing the run's own recorded numbers (compared with
the CSVs written beside them), one colour and line style per controller in every figure, and a
reused figure drawing the same pixels as a new one."""

import io
import itertools
import os

import matplotlib.colors as mcolors
import numpy as np
import pytest

from nwmr_cosim.paper import study as paper
from nwmr_cosim.paper import canvas, figures
from nwmr_cosim.paper import sliding as plots_sliding
from nwmr_cosim.paper import sliding_runs

EXPS = ("offset", "load", "disturbance")
DURATION = 2.0


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """(outdir, scenarios, results, files) of a 2 s paper run written like `nwmr-cosim paper`:
    results hold the sliding figures' faster-period runs too, under their own names."""
    out = str(tmp_path_factory.mktemp("plots"))
    scs = paper.paper_scenarios(DURATION)
    res = paper.run_scenarios(scs, extra=sliding_runs.faster_scenarios(scs))
    files, _, _ = paper.write_outputs(out, scs, res, paper_mode=True, faster=res)
    return out, scs, res, files


def _csv(path):
    return np.genfromtxt(path, delimiter=",", names=True)


def _png_header(path):
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    assert data[12:16] == b"IHDR", path
    assert data[-8:-4] == b"IEND", path                    # complete, not a half-written file
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


EXPECTED = {"fig5_offset_tracking.png": "tracking", "fig6_offset_inputs.png": "inputs",
            "fig7_load_tracking.png": "tracking", "fig8_load_inputs.png": "inputs",
            "fig9_disturbance_errors.png": "errors", "fig10_disturbance_inputs.png": "inputs",
            "offset_sliding.png": "sliding", "load_sliding.png": "sliding",
            "disturbance_sliding.png": "sliding"}


def test_every_figure_is_a_png_of_its_stated_size(written):
    out, _, _, files = written
    pngs = {os.path.basename(str(f)) for f in files if str(f).endswith(".png")}
    assert pngs == set(EXPECTED)
    for name, kind in EXPECTED.items():
        assert _png_header(os.path.join(out, name)) == figures.png_size(kind), name
    assert figures.png_size("inputs") == (1200, 850)


def test_report_lists_every_figure_with_a_sentence(written):
    out = written[0]
    rep = open(os.path.join(out, "report.md"), encoding="utf-8").read()
    for name in EXPECTED:
        cap = figures.figure_caption(name)
        assert len(cap) > 30 and f"`{name}`: {cap}" in rep, name
    assert figures.figure_caption("fig6_offset_inputs.png").startswith("Like the paper's Fig. 6")
    pos = [rep.index(f"`{n}`") for n in ("fig5_offset_tracking.png", "fig10_disturbance_inputs.png",
                                          "offset_sliding.png")]
    assert pos == sorted(pos)                               # Figs. 5-10 in order, then the new ones


def _inputs(sc, runs, reuse=False):
    win = sc.metrics_window() or (0.0, sc.duration)
    return figures.inputs_figure(runs, "t", win, figures.zoom_window(sc, win), reuse=reuse), win


@pytest.mark.parametrize("exp", EXPS)
def test_inputs_figure_draws_each_controllers_own_torques(written, exp):
    out, scs, res, _ = written
    sc = next(s for s in scs if s.name == exp)
    fig, win = _inputs(sc, res[exp])
    axs = fig.nwmr_axs
    assert axs.shape == (4, 3)
    zoom = figures.zoom_window(sc, win)
    for i, c in enumerate(sc.controllers):
        row = axs[i]
        for j, key in ((0, "tau_R"), (1, "tau_L")):
            (line,) = row[j].get_lines()                       # one line, this controller's
            assert line.get_label() == f"{c} {key}"
            assert line.get_drawstyle() == "steps-post"        # zero-order hold
            assert mcolors.to_hex(line.get_color()) == figures.STYLES[c]["color"].lower()
            d = _csv(os.path.join(out, f"{exp}_{c}.csv"))
            m = (d["t"] >= win[0] - 1e-9) & (d["t"] <= win[1] + 1e-9)
            np.testing.assert_array_equal(line.get_xdata(), d["t"][m])
            np.testing.assert_array_equal(line.get_ydata(), d[key][m])
        zl = {ln.get_label(): ln for ln in row[2].get_lines()}
        assert set(zl) == {f"{c} tau_R zoom", f"{c} tau_L zoom"}
        x = zl[f"{c} tau_R zoom"].get_xdata()
        assert x[0] >= zoom[0] - 1e-9 and x[-1] <= zoom[1] + 1e-9 and 15 <= len(x) <= 21
    # every controller's data differs from the others' (no line drawn twice)
    ys = [axs[i, 0].get_lines()[0].get_ydata() for i in range(4)]
    assert all(not np.array_equal(a, b) for a, b in itertools.combinations(ys, 2))


def test_zoom_window_is_on_the_shock_or_the_middle():
    off, _, dist = paper.paper_scenarios()
    assert figures.zoom_window(off, (0.0, 20.0)) == pytest.approx((10.0, 10.2))
    assert figures.zoom_window(dist, (11.0, 18.0)) == pytest.approx((12.0, 12.2))
    assert figures.zoom_window(dist, (0.0, 2.0)) == pytest.approx((1.0, 1.2))   # shock outside


def test_sliding_figure_draws_the_runs_and_the_faster_runs_s(written):
    out, scs, res, _ = written
    sc = next(s for s in scs if s.name == "load")
    fig = plots_sliding.sliding_job_figure(sc, res["load"], out,
                                           faster=res[sliding_runs.faster_name(sc)])
    win = plots_sliding.sliding_window(sc)
    assert win == (0.0, 1.0)
    axs = np.array(fig.axes).reshape(4, 2)
    fast_T = plots_sliding.FAST_PERIOD
    for k, (c, i) in enumerate([(c, i) for c in ("CSMDC", "AFNTSMDC") for i in (1, 2)]):
        for j, path, col in ((0, f"load_{c}.csv", f"diag_s{i}"),
                             (1, f"load_{c}_T{fast_T:g}_sliding.csv", f"s{i}")):
            (line,) = axs[k, j].get_lines()
            assert line.get_label() == f"{c} s_{i}"
            d = _csv(os.path.join(out, path))
            m = (d["t"] >= win[0] - 1e-9) & (d["t"] <= win[1] + 1e-9)
            np.testing.assert_array_equal(line.get_ydata(), d[col][m])
            # the printed share of samples inside the layer from the first one inside on,
            # recomputed from the CSV
            a = np.abs(d[col][m])
            a = a[np.nonzero(a <= 0.04)[0][0]:]
            (txt,) = axs[k, j].texts
            assert (f"{100 * np.mean(a <= 0.04):.0f} % of samples inside, max |s_{i}| = "
                    f"{a.max():.3g}") in txt.get_text()
        lo, hi = axs[k, 0].get_ylim()
        assert (lo, hi) == pytest.approx((-0.2, 0.2))       # zoomed on the 0.04 layer
    d = _csv(os.path.join(out, f"load_CSMDC_T{fast_T:g}_sliding.csv"))
    assert d["t"][1] - d["t"][0] == pytest.approx(fast_T) and d["t"][-1] == pytest.approx(1.0)


def test_the_faster_runs_data_written_apart_are_the_files_the_figures_jobs_write(written,
                                                                                 tmp_path):
    """figure_jobs(csvs=False) leaves the sliding figures' faster-run data to faster_csv_jobs,
    which write the same files, byte for byte, as the figure jobs do themselves; a figure
    without faster runs has none."""
    from nwmr_cosim.paper.sliding import write_faster_csvs
    _, scs, res, _ = written
    for d, csvs in (("own", True), ("apart", False)):
        os.makedirs(tmp_path / d)
        for j in figures.figure_jobs(str(tmp_path / d), scs, res, True, faster=res, csvs=csvs):
            if j.kind == "sliding":
                j()
    assert not list((tmp_path / "apart").glob("*_sliding.csv"))
    paths = [p for j in figures.faster_csv_jobs(str(tmp_path / "apart"), scs, res, faster=res)
             for p in j().split("\0")]
    own = sorted((tmp_path / "own").glob("*_sliding.csv"))
    assert len(own) == 6 and sorted(map(os.path.basename, paths)) == [p.name for p in own]
    for p in own:
        assert (tmp_path / "apart" / p.name).read_bytes() == p.read_bytes()
    sc = scs[0]
    assert write_faster_csvs(sc, res[sc.name], str(tmp_path), faster=None) == []
    figures.plt.close("all")


def test_each_controller_has_one_style_in_every_figure(written):
    _, scs, res, _ = written
    sc = scs[0]
    runs = res[sc.name]
    figs = [figures.tracking_figure(runs, "t"), _inputs(sc, runs)[0],
            figures.errors_figure(runs, "t", (0.0, 1.0)),
            plots_sliding.sliding_figure("t", [("h", {c: runs[c] for c in ("CSMDC", "AFNTSMDC")},
                                                {"CSMDC": (0.04, 0.04), "AFNTSMDC": (0.04, 0.04)},
                                                {})], (0.0, 1.0))]
    seen = {}
    for fig in figs:
        for ax in fig.axes:
            for ln in ax.get_lines():
                c = ln.get_label().split(" ")[0]
                if c not in figures.STYLES:
                    continue
                seen.setdefault(c, set()).add((mcolors.to_hex(ln.get_color()), ln.get_linestyle()))
    assert set(seen) == set(figures.STYLES)
    for c, styles in seen.items():
        assert len(styles) == 1, (c, styles)                # one colour + dash in all figures
    # grey print: the four grey levels (luma) differ, and so do the dash patterns
    luma = [np.dot(mcolors.to_rgb(s["color"]), (0.299, 0.587, 0.114))
            for s in figures.STYLES.values()]
    assert min(abs(a - b) for a, b in itertools.combinations(luma, 2)) > 0.1
    assert len({s["ls"] for s in figures.STYLES.values()}) == 4


def _pixels(fig):
    buf = io.BytesIO()
    with figures.plt.rc_context({"path.simplify_threshold": 1.0}):
        fig.savefig(buf, format="raw", dpi=figures.DPI)
    return buf.getvalue()


@pytest.mark.slow
def test_a_reused_figure_draws_the_same_pixels_as_a_new_one(written):
    _, scs, res, _ = written
    off, load, dist = scs
    fresh = [_pixels(figures.tracking_figure(res["load"], "t")),
             _pixels(_inputs(load, res["load"])[0]),
             _pixels(figures.errors_figure(res["load"], "t", (0.0, 2.0)))]
    canvas.CACHE.clear()
    _pixels(figures.tracking_figure(res["offset"], "x", reuse=True))  # another experiment first
    _pixels(_inputs(dist, res["disturbance"], reuse=True)[0])
    _pixels(figures.errors_figure(res["offset"], "x", (0.5, 1.0), reuse=True))
    again = [_pixels(figures.tracking_figure(res["load"], "t", reuse=True)),
             _pixels(_inputs(load, res["load"], reuse=True)[0]),
             _pixels(figures.errors_figure(res["load"], "t", (0.0, 2.0), reuse=True))]
    assert len(canvas.CACHE) == 3
    for a, b, kind in zip(fresh, again, ("tracking", "inputs", "errors")):
        assert a == b, kind


def test_a_figure_without_its_faster_runs_leaves_a_note_and_never_simulates(written, monkeypatch,
                                                                           tmp_path):
    _, scs, res, _ = written

    def boom(*a, **k):
        raise AssertionError("a figure started a simulation")
    from nwmr_cosim.sim import runner
    monkeypatch.setattr(runner, "run_one", boom)
    monkeypatch.setattr(runner, "master_for", boom)
    monkeypatch.setattr(paper, "run_scenarios", boom)
    fig = plots_sliding.sliding_job_figure(scs[0], res["offset"], str(tmp_path))
    axs = np.array(fig.axes).reshape(4, 2)
    assert "extra run not possible (not made before the figure)" in axs[0, 1].get_title()
    assert all(not ax.get_lines() for ax in axs[:, 1]) and all(ax.get_lines() for ax in axs[:, 0])
    assert not os.listdir(tmp_path)                       # no data file for a run that did not run


@pytest.mark.slow
def test_run_mode_figures_follow_the_scenario(tmp_path):
    """A scenario already at the faster period gets a one-column sliding figure and no extra
    runs; without CSMDC/AFNTSMDC there is no sliding figure."""
    import dataclasses
    from nwmr_cosim.scenario.scenario import builtin
    sc = dataclasses.replace(builtin("offset"), name="quick", step=plots_sliding.FAST_PERIOD,
                             duration=0.5, controllers=["CKC", "CSMDC"]).validate()
    res = paper.run_scenarios([sc])
    paths = figures.make_figures(str(tmp_path), [sc], res, paper_mode=False)
    assert sorted(os.path.basename(p) for p in paths) == [
        "quick_inputs.png", "quick_sliding.png", "quick_tracking.png"]
    assert sorted(os.listdir(tmp_path)) == sorted(os.path.basename(p) for p in paths)
    fig = plots_sliding.sliding_job_figure(sc, res["quick"], str(tmp_path))
    assert len(fig.axes) == 2 and fig.axes[0].get_lines()[0].get_label() == "CSMDC s_1"
    only = dataclasses.replace(sc, name="ckc", controllers=["CKC"]).validate()
    jobs = figures.figure_jobs(str(tmp_path), [only], paper.run_scenarios([only]), False)
    assert len(jobs) == 2


@pytest.mark.slow
def test_figures_built_ahead_are_the_ones_the_jobs_use_and_draw_the_same(written, tmp_path):
    """figures.prewarm predicts every (kind, layout) of figure_jobs from the scenarios alone: the
    jobs after it build no figure of their own, and write the same pixels as jobs without it."""
    _, scs, res, _ = written
    faster = paper.run_scenarios([], extra=sliding_runs.faster_scenarios(scs))
    pngs = {}
    for d, ahead in (("new", False), ("ahead", True)):
        canvas.CACHE.clear()
        figures.plt.close("all")
        if ahead:
            figures.prewarm(scs, paper_mode=True)
            built = dict(canvas.CACHE)
            assert set(built) == {("sliding", (4, 2)), ("inputs", (4,)), ("tracking", ()),
                                  ("errors", ())}
        os.makedirs(tmp_path / d)
        pngs[d] = sorted(j() for j in figures.figure_jobs(str(tmp_path / d), scs, res, True,
                                                         faster=faster))
    assert canvas.CACHE == built                      # the same Figure objects, no new ones
    assert len(pngs["new"]) == len(EXPECTED)
    for a, b in zip(pngs["new"], pngs["ahead"]):
        assert os.path.basename(a) == os.path.basename(b)
        assert np.array_equal(_decode(a), _decode(b)), a
    canvas.CACHE.clear()
    figures.plt.close("all")


def test_figures_are_built_ahead_only_while_the_runs_go_on(written):
    """figures.prewarm(running=...): a figure built ahead once the runs are over would delay
    every figure, so it builds while running() says the runs go on and leaves the rest to the
    figure jobs (built there on first use)."""
    _, scs, _, _ = written
    answers = iter([True, True, False])
    canvas.CACHE.clear()
    figures.prewarm(scs, paper_mode=True, running=lambda: next(answers))
    assert list(canvas.CACHE) == [("sliding", (4, 2)), ("inputs", (4,))]
    canvas.CACHE.clear()
    figures.prewarm(scs, paper_mode=True, running=lambda: False)
    assert not canvas.CACHE
    figures.plt.close("all")


def _decode(path):
    from PIL import Image
    with Image.open(path) as im:
        return np.asarray(im.convert("RGBA"))


@pytest.mark.slow
def test_faster_runs_made_beside_the_experiment_are_the_ones_the_figure_would_make(written,
                                                                                 tmp_path):
    """The faster-period runs of sliding_runs.faster_scenarios, run in the experiments' pool,
    give the sliding figure and its CSVs exactly what the figure's own runs give."""
    out, scs, res, _ = written
    sc = next(s for s in scs if s.name == "disturbance")
    (fast,) = sliding_runs.faster_scenarios([sc])
    assert fast.name == "disturbance_T0.002" and fast.controllers == ["CSMDC", "AFNTSMDC"]
    assert fast.duration == pytest.approx(plots_sliding.sliding_window(sc)[1])
    ahead = paper.run_scenarios([], extra=[fast])[fast.name]
    # what the figure itself ran before figures stopped simulating: the one scenario alone
    alone = sliding_runs.faster_scenario(sc, plots_sliding.FAST_PERIOD, fast.duration,
                                         fast.controllers)
    own = paper.run_scenarios([alone])[alone.name]
    dirs = [tmp_path / "own", tmp_path / "ahead"]
    for d, given in zip(dirs, (own, ahead)):
        os.makedirs(d)
        fig = plots_sliding.sliding_job_figure(sc, res[sc.name], str(d), faster=given)
        d.joinpath("fig.raw").write_bytes(_pixels(fig))
        figures.plt.close(fig)
    for name in ("fig.raw", "disturbance_CSMDC_T0.002_sliding.csv",
                 "disturbance_AFNTSMDC_T0.002_sliding.csv"):
        assert (dirs[0] / name).read_bytes() == (dirs[1] / name).read_bytes(), name
    # runs of other controllers than the figure draws are not taken: a note, no data file
    fresh = tmp_path / "partial"
    os.makedirs(fresh)
    fig = plots_sliding.sliding_job_figure(sc, res[sc.name], str(fresh),
                                           faster={"CSMDC": ahead["CSMDC"]})
    assert "not made before the figure" in fig.axes[1].get_title()
    figures.plt.close(fig)
    assert not os.listdir(fresh)


def _savefig_png(fig):
    """The PNG of matplotlib's own savefig: its Agg canvas (its text path) and Pillow's encoder."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    with figures.plt.rc_context({"path.simplify_threshold": 1.0}):
        fig.savefig(buf, format="png", dpi=figures.DPI)
    return buf.getvalue()


def _decoded(png):
    from PIL import Image
    with Image.open(io.BytesIO(png)) as im:
        return im.mode, im.info.get("Software"), np.asarray(im)


@pytest.mark.slow
def test_written_figures_are_the_pixels_of_matplotlibs_savefig(written, monkeypatch, tmp_path):
    """canvas.png_bytes (text from the per-process caches, rows unfiltered at zlib level 1)
    decodes to savefig's pixels, mode and Software text, for every paper figure, with cold
    and with warm caches."""
    _, scs, res, _ = written
    assert canvas._CACHED_TEXT      # the matplotlib installed here: the cached text path is tested
    for v in canvas.TEXT_CACHE.values():
        v.clear()
    got = []

    def save(fig, outdir, name):
        got.append((name, _decoded(_savefig_png(fig)), _decoded(canvas.png_bytes(fig))))
        return name
    monkeypatch.setattr(figures, "_save", save)
    for _ in range(2):                                   # cold, then warm caches
        for j in figures.figure_jobs(str(tmp_path), scs, res, True, faster=res):
            j()
        assert all(canvas.TEXT_CACHE.values())       # layouts, glyphs, metrics, heights
    assert len(got) == 2 * len(EXPECTED)
    for name, (mode_a, sw_a, a), (mode_b, sw_b, b) in got:
        assert (mode_a, sw_a) == (mode_b, sw_b) == ("RGBA", sw_a) and sw_a.startswith("Matplotlib")
        assert np.array_equal(a, b), name


def test_cached_text_draws_matplotlibs_pixels_at_any_position_angle_and_antialiasing():
    """Text at fractional positions, rotated, not antialiased, mathtext, a fallback glyph: the
    cached renderer draws the pixels of matplotlib's own, cold and warm."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(4.1, 3.3), dpi=100)
    for k in range(40):
        fig.text(0.013 * k + 0.0071 * (k % 7), 0.021 * k + 0.003, f"x_{k % 5} = −{k * 1.37:g}",
                 rotation=(0, 90, 33.3, 180)[k % 4], fontsize=6 + k % 5,
                 antialiased=bool(k % 3))
    for i, j, rot in itertools.product(range(15), range(15), (0, 90)):  # one glyph at many
        fig.text(0.45 + 0.0337 * i, 0.05 + 0.0371 * j, "5", fontsize=7, rotation=rot)  # sub-pixel
    for k, (rot, aa) in enumerate(itertools.product((0, 90), (True, False))):
        fig.text(0.05 + 0.1 * k, 0.9, "5", rotation=rot, antialiased=aa)   # 41 px apart
    for k, size in enumerate((7, 12)):                         # one string at two sizes
        fig.text(0.05, 0.7 - 0.1 * k, "55 W", fontsize=size)
    fig.text(0.5, 0.5, r"$\varrho_1 = \frac{1}{2}$")
    fig.text(0.2, 0.8, "\u2713 ok")                       # a glyph outside DejaVu's usual range
    plain = _decoded(_savefig_png(fig))[2]
    for v in canvas.TEXT_CACHE.values():
        v.clear()
    for _ in range(2):
        assert np.array_equal(_decoded(canvas.png_bytes(fig))[2], plain)
    assert canvas.TEXT_CACHE["glyph"]


def test_encoded_png_decodes_to_its_pixels_with_savefigs_metadata():
    rng = np.random.default_rng(3)
    rgba = rng.integers(0, 256, size=(17, 23, 4), dtype=np.uint8)
    mode, software, back = _decoded(canvas.encode_png(rgba, 100))
    assert mode == "RGBA" and np.array_equal(back, rgba) and software.startswith("Matplotlib")
    from PIL import Image
    with Image.open(io.BytesIO(canvas.encode_png(rgba, 100))) as im:
        assert [round(d) for d in im.info["dpi"]] == [100, 100]


def test_the_text_cache_is_used_only_with_the_matplotlib_releases_it_was_checked_against():
    """Its private calls may keep their names in another release and draw otherwise: that
    release draws with matplotlib's own text path (the figures then cost more, never differ)."""
    from nwmr_cosim.paper import canvas
    assert canvas._text_cache_usable("3.11.2") == canvas._text_cache_usable()
    assert not canvas._text_cache_usable("3.12.0")
    assert not canvas._text_cache_usable("4.0.0rc1")
    assert not canvas._text_cache_usable("3.10.8")


def test_ticks_are_computed_once_per_axis_and_draw_and_draw_matplotlibs_pixels(monkeypatch):
    """canvas._memoise_ticks: one Axis._update_ticks per axis and view per draw instead of one
    per caller (the axis, its spine, its label, the title above it), the same pixels as
    savefig, shared axes and a datalim aspect (which moves the limits during the draw)
    included, and nothing left on the axes after the draw."""
    from matplotlib.axis import Axis
    assert canvas._MEMO_TICKS        # the matplotlib installed here: the memo is tested
    fig, axs = figures.plt.subplots(2, 2, figsize=(5, 4), dpi=figures.DPI, sharex="col")
    for k, ax in enumerate(axs.ravel()):
        ax.plot(np.linspace(0, 1 + k, 50), np.sin(np.linspace(0, 3 + k, 50)) * 10 ** k)
        ax.set_title(f"({k}) a title over tick labels {k}")
        ax.set_ylabel("y")
    axs[0, 0].tick_params(labelbottom=False)
    axs[1, 1].set_aspect("equal", adjustable="datalim")
    calls = []
    real = Axis._update_ticks
    monkeypatch.setattr(Axis, "_update_ticks", lambda self: calls.append(self) or real(self))
    plain = _decoded(_savefig_png(fig))[2]
    n_plain = len(calls)
    calls.clear()
    ours = _decoded(canvas.png_bytes(fig))[2]
    n_axes = 2 * len(fig.axes)
    assert n_plain > 2 * n_axes and len(calls) <= n_axes + 2   # +2: the aspect moves 2 limits
    assert np.array_equal(ours, plain)
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            assert not {"_update_ticks", "_get_ticklabel_bboxes"} & set(vars(axis))
    figures.plt.close(fig)


def test_the_ticks_memo_is_used_only_with_the_matplotlib_releases_it_was_checked_against():
    assert canvas._ticks_memo_usable("3.11.2") == canvas._ticks_memo_usable()
    assert not canvas._ticks_memo_usable("3.12.0")
    assert not canvas._ticks_memo_usable("3.10.8")


def _child_draws(fig, conn):
    n_layouts = len(canvas.TEXT_CACHE["layout"])
    conn.send((n_layouts, _decoded(canvas.png_bytes(fig))[2]))
    conn.close()


def _text_fig():
    from matplotlib.figure import Figure
    fig = Figure(figsize=(3, 2), dpi=100)
    fig.text(0.1, 0.5, "forked 0.123 s_1 (m/s)", fontsize=9)
    fig.text(0.1, 0.2, "\u2713 rotated", fontsize=8, rotation=33.3)   # a fallback font's glyph
    return fig


def _clear_text_caches():
    for v in canvas.TEXT_CACHE.values():
        v.clear()
    for v in canvas._DISK["known"].values():
        v.clear()
    canvas._DISK["read"] = False


def test_a_forked_child_draws_its_parents_layouts_with_its_own_fonts_and_the_same_pixels():
    """The text caches hold plain values (fonts named by their files), so a forked child (the
    paper's figure process) keeps its parent's layouts; the glyphs it must render it renders
    with its own FT2Font objects (a parent's, read through a file offset parent and child
    share, gave FreeType's "invalid outline" when both drew): the parent's pixels."""
    import multiprocessing as mp
    fig = _text_fig()
    _clear_text_caches()
    parent = _decoded(canvas.png_bytes(fig))[2]
    assert canvas.TEXT_CACHE["layout"]
    canvas.TEXT_CACHE["glyph"].clear()      # the child lays the strings out again to render
    ctx = mp.get_context("fork")
    r, w = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child_draws, args=(fig, w))
    p.start()
    n_layouts, child = r.recv()
    p.join(30)
    assert p.exitcode == 0 and n_layouts == len(canvas.TEXT_CACHE["layout"]) > 0
    assert np.array_equal(child, parent)


def test_the_text_caches_disk_copy_gives_the_next_process_every_entry_and_the_same_pixels(
        monkeypatch, tmp_path):
    """save_text_cache writes what a process added; a process starting from load_text_cache
    draws the same strings without laying out, measuring or rendering any of them again (no
    entry added), savefig's pixels; its bitmaps dropped, it renders them from the loaded
    layouts, the same pixels; nothing is written when nothing was added."""
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(tmp_path))
    fig = _text_fig()
    plain = _decoded(_savefig_png(fig))[2]
    _clear_text_caches()
    assert np.array_equal(_decoded(canvas.png_bytes(fig))[2], plain)
    sizes = {k: len(v) for k, v in canvas.TEXT_CACHE.items()}
    assert all(sizes.values())
    canvas.save_text_cache()
    path = tmp_path / "text" / canvas.TEXT_CACHE_FILE
    stamp = path.stat().st_mtime_ns
    _clear_text_caches()
    canvas.load_text_cache()
    assert {k: len(v) for k, v in canvas.TEXT_CACHE.items()} == sizes
    assert np.array_equal(_decoded(canvas.png_bytes(fig))[2], plain)
    assert {k: len(v) for k, v in canvas.TEXT_CACHE.items()} == sizes    # all hits
    canvas.save_text_cache()
    assert path.stat().st_mtime_ns == stamp                              # nothing new
    canvas.TEXT_CACHE["glyph"].clear()
    assert np.array_equal(_decoded(canvas.png_bytes(fig))[2], plain)
    assert len(canvas.TEXT_CACHE["glyph"]) == sizes["glyph"]
    _clear_text_caches()


_FRESH = """
import sys
from nwmr_cosim.paper import canvas
from matplotlib.figure import Figure
canvas.load_text_cache()
before = {k: len(v) for k, v in canvas.TEXT_CACHE.items()}
fig = Figure(figsize=(3, 2), dpi=100)
fig.text(0.1, 0.5, "forked 0.123 s_1 (m/s)", fontsize=9)
fig.text(0.1, 0.2, "\\u2713 rotated", fontsize=8, rotation=33.3)
canvas.png_bytes(fig)
print(before == {k: len(v) for k, v in canvas.TEXT_CACHE.items()} and all(before.values()))
"""


@pytest.mark.slow
def test_the_text_caches_disk_copy_serves_an_interpreter_of_another_hash_seed(tmp_path):
    """The entries' keys are the same in every process (font files, not hashes of objects):
    a fresh interpreter with another string-hash seed draws the same text from the disk copy
    without adding an entry."""
    import subprocess
    import sys
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "NWMR_COSIM_CACHE": str(tmp_path), "PYTHONPATH": root}
    outs = []
    for seed in ("1", "2", "3"):
        done = subprocess.run([sys.executable, "-c", _FRESH], env={**env, "PYTHONHASHSEED": seed},
                              capture_output=True, text=True, timeout=120, check=True)
        outs.append(done.stdout.strip())
        if seed == "1":              # the first one found nothing and wrote what it drew
            path = tmp_path / "text" / canvas.TEXT_CACHE_FILE
            code = _FRESH.replace("canvas.png_bytes(fig)",
                                  "canvas.png_bytes(fig); canvas.save_text_cache()")
            subprocess.run([sys.executable, "-c", code], env={**env, "PYTHONHASHSEED": seed},
                           capture_output=True, text=True, timeout=120, check=True)
            assert path.is_file()
    assert outs == ["False", "True", "True"]


@pytest.mark.parametrize("spoil", ["truncated", "a flipped bit", "another matplotlib", "font file changed"])
def test_a_stale_or_broken_disk_copy_of_the_text_caches_is_ignored(monkeypatch, tmp_path, spoil):
    """A disk copy that cannot be read, of another matplotlib (or FreeType, or text setting),
    or naming a font file changed since it was written, loads nothing (the text is laid out
    again: the same pixels), and the next save replaces it."""
    import pickle
    import shutil
    from nwmr_cosim.core.io import framed, unframed
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(tmp_path))
    fig = _text_fig()
    _clear_text_caches()
    first = _decoded(canvas.png_bytes(fig))[2]
    canvas.save_text_cache()
    path = tmp_path / "text" / canvas.TEXT_CACHE_FILE
    if spoil == "truncated":
        path.write_bytes(path.read_bytes()[:100])
    elif spoil == "a flipped bit":   # in a glyph bitmap's bytes: still a pickle, a wrong pixel
        data = bytearray(path.read_bytes())
        payload = unframed(canvas._TEXT_MAGIC, bytes(data))
        head = len(data) - len(payload)
        bitmap = next(b for b, *_ in pickle.loads(payload)["glyph"].values() if any(b))
        at = head + payload.rindex(bitmap) + len(bitmap) // 2
        data[at] ^= 0x10
        assert pickle.loads(bytes(data[head:]))["glyph"]      # still reads, a pixel changed
        path.write_bytes(bytes(data))
    elif spoil == "another matplotlib":
        doc = pickle.loads(unframed(canvas._TEXT_MAGIC, path.read_bytes()))
        doc["stamp"] = (doc["stamp"][0], "3.10.0", *doc["stamp"][2:])
        path.write_bytes(framed(canvas._TEXT_MAGIC, pickle.dumps(doc)))
    else:                            # the same file names, one font now a copy of another age
        fonts = tmp_path / "fonts"
        fonts.mkdir()
        doc = pickle.loads(unframed(canvas._TEXT_MAGIC, path.read_bytes()))
        font = next(iter(doc["fonts"]))
        copy = shutil.copy(font, fonts / os.path.basename(font))
        os.utime(copy, ns=(1, 1))
        monkeypatch.setattr(canvas, "_font_stats",
                            lambda files: {f: (os.stat(f).st_size, os.stat(copy).st_mtime_ns)
                                           for f in files})
    _clear_text_caches()
    canvas.load_text_cache()
    assert not any(canvas.TEXT_CACHE.values())
    # a new figure: matplotlib keeps its own metrics per renderer
    assert np.array_equal(_decoded(canvas.png_bytes(_text_fig()))[2], first)
    monkeypatch.undo()
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(tmp_path))
    canvas.save_text_cache()
    _clear_text_caches()
    canvas.load_text_cache()
    assert all(canvas.TEXT_CACHE.values())
    _clear_text_caches()
