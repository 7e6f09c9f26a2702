"""The figures' canvas: matplotlib on the Agg backend, sizes, each controller's one colour and
line style, the per-process cache of reusable figures (a figure's axes and ticks cost about
half of drawing it; a reused figure draws the same pixels as a new one: tests/test_plots.py),
and the PNG file of a figure (``png_bytes``: the same pixels as ``savefig``, drawn with a
per-process cache of text layouts, glyph bitmaps and text metrics, kept on disk between
commands (``load_text_cache``, ``save_text_cache``), each axis's ticks computed once per draw,
encoded unfiltered at zlib level 1).
Shared by the paper's figures (``plots``) and the sliding-variable figure (``sliding``).
"""

from __future__ import annotations

import fcntl
import math
import os
import pickle
import struct
import zlib

import numpy as np

from fmu_build.cache import cache_dir

from ..core.frames import use_file_backend
from ..core.io import atomic_write_bytes, framed, unframed

use_file_backend()               # Agg, but never a notebook's inline backend switched off
import matplotlib  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import font_manager, ft2font  # noqa: E402
from matplotlib.backends import backend_agg  # noqa: E402
from matplotlib import axis as maxis  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

__all__ = ["plt", "DPI", "FIGSIZE", "STYLES", "OTHER", "png_size", "style", "CACHE",
           "reusable_figure", "grid", "png_bytes", "encode_png", "TEXT_CACHE", "TEXT_CACHE_FILE",
           "load_text_cache", "save_text_cache"]

DPI = 100
FIGSIZE = {"tracking": (11.0, 8.5), "inputs": (12.0, 8.5), "errors": (9.0, 7.0),
           "sliding": (12.0, 8.5)}
# grey levels (luma) 0.34, 0.64, 0.47, 0.0: distinct in a grey print, and the dashes differ too
STYLES = {"CKC": {"color": "#0072B2", "ls": "-"},
          "RSMKC": {"color": "#E69F00", "ls": "--"},
          "CSMDC": {"color": "#D55E00", "ls": "-."},
          "AFNTSMDC": {"color": "#000000", "ls": ":"}}
OTHER = {"color": "#777777", "ls": "-"}
_REF = {"color": "#BBBBBB", "ls": "-", "lw": 3.0}
def png_size(kind):
    """(width, height) in pixels of a figure of this kind ("tracking", "inputs", "errors",
    "sliding")."""
    w, h = FIGSIZE[kind]
    return int(round(w * DPI)), int(round(h * DPI))


def style(controller, **kw):
    """Line keywords of a controller (its fixed colour and line style) plus `kw`."""
    return {**STYLES.get(controller, OTHER), "lw": 1.2, "label": controller, **kw}


CACHE = {}     # (kind, layout) -> Figure, reused by the figure jobs of one process


def reusable_figure(kind, layout, build, reuse):
    """A figure of this kind and layout: `build()`'s, or with reuse the one this process built
    before, its data artists removed (axes and their ticks are about half of a figure's cost,
    and a reused figure draws the same pixels as a new one: tests/test_plots.py)."""
    fig = CACHE.get((kind, layout)) if reuse else None
    if fig is None:
        fig = build()
        if reuse:
            fig.nwmr_reused = True
            CACHE[(kind, layout)] = fig
        return fig
    for ax in fig.axes:
        for a in (*ax.lines, *ax.patches, *ax.texts, *ax.collections):
            a.remove()
        if ax.get_legend() is not None:
            ax.get_legend().remove()
        ax.relim()
        ax.set_autoscale_on(True)
    return fig


def grid(axs, nx=6, ny=5):
    """Grid, and at most nx / ny major ticks: ticks are most of a figure's drawing time (each
    is two lines and a label), so fewer ticks draw faster."""
    for ax in axs:
        ax.grid(True, alpha=0.3, lw=0.6)
        ax.xaxis.set_major_locator(MaxNLocator(nx))
        ax.yaxis.set_major_locator(MaxNLocator(ny))




# ---- the PNG file -------------------------------------------------------------------------------

_SOFTWARE = f"Matplotlib version{matplotlib.__version__}, https://matplotlib.org/"


def _chunk(tag, data):
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))


def encode_png(rgba, dpi):
    """An 8-bit RGBA PNG of `rgba` (h x w x 4 uint8) with savefig's metadata (Software, pHYs).

    Every row is stored unfiltered (filter type 0) and deflated at zlib level 1: Pillow picks a
    filter per row by trying all five, which on these figures (white, thin lines) costs twice
    the deflate and gives a larger file (bench/bench_figures.py, 2026-12-22). The decoded
    pixels are the same whatever the filter (PNG's filters are lossless).

    Parameters
    ----------
    rgba : ndarray
        (h, w, 4) uint8, rows top to bottom.
    dpi : float
        Resolution written in pHYs (pixels per metre, rounded as Pillow does).

    Returns
    -------
    bytes
        The PNG file.
    """
    h, w, _ = rgba.shape
    rows = np.empty((h, 1 + 4 * w), np.uint8)
    rows[:, 0] = 0                                       # filter type 0 (None) on every row
    rows[:, 1:] = rgba.reshape(h, 4 * w)
    ppm = int(dpi / 0.0254 + 0.5)
    return b"".join((b"\x89PNG\r\n\x1a\n",
                     _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)),
                     _chunk(b"tEXt", b"Software\0" + _SOFTWARE.encode("latin-1")),
                     _chunk(b"pHYs", struct.pack(">IIB", ppm, ppm, 1)),
                     _chunk(b"IDAT", zlib.compress(rows.tobytes(), 1)),
                     _chunk(b"IEND", b"")))


# ---- text drawn from a per-process cache, kept on disk between commands ------------------------

# per process, bounded by _TEXT_CACHE_MAX entries each: string layouts, glyph bitmaps, string
# (width, height, descent), font (ascent, descent, line gap). Keys name fonts by their files
# (_font_files), never by FT2Font objects, so the entries are plain values: a forked child
# keeps them, and they are the same in every process (the disk copy, TEXT_CACHE_FILE)
TEXT_CACHE = {"layout": {}, "glyph": {}, "metrics": {}, "heights": {}}
_TEXT_CACHE_MAX = 20000
_PROP_FILES = {}      # hash(FontProperties) -> its font files, as matplotlib finds them
_DISK = {"read": False, "known": {k: set() for k in TEXT_CACHE}}   # keys the disk copy holds
TEXT_CACHE_FILE = "agg-text.pickle"


def _font_files(prop):
    """The font files (path, face index) that draw `prop`, in matplotlib's fallback order:
    what ``RendererAgg._prepare_font`` opens, and a font key that is the same in every
    process (FontProperties' hash is not: strings hash differently per process)."""
    key = hash(prop)        # FontProperties.__eq__ is the equality of this hash's fields
    hit = _PROP_FILES.get(key)
    if hit is None:
        found = font_manager.fontManager._find_fonts_by_props(prop)  # as _prepare_font (mpl 3.11)
        hit = tuple((os.path.realpath(getattr(f, "path", f)), getattr(f, "face_index", 0))
                    for f in found)
        if len(_PROP_FILES) < _TEXT_CACHE_MAX:
            _PROP_FILES[key] = hit
    return hit


# the matplotlib releases whose private Agg text path _CachedRenderer follows and whose pixels
# tests/test_plots.py compared: another release (whose private calls may keep their names and
# change what they do) draws with matplotlib's own draw_text, so a figure never changes silently
TEXT_CACHE_RELEASES = ((3, 11),)


def _release(version):
    try:
        return tuple(int(x) for x in version.split(".")[:2])
    except ValueError:
        return None


def _text_cache_usable(version=matplotlib.__version__):
    """Whether matplotlib's Agg text path is the one _CachedRenderer follows (matplotlib 3.11's
    per-glyph drawing); otherwise figures draw text with matplotlib's own draw_text."""
    font_cls = getattr(ft2font, "FT2Font", None)
    return (_release(version) in TEXT_CACHE_RELEASES
            and hasattr(backend_agg.RendererAgg, "_draw_text_glyphs_and_boxes")
            and font_cls is not None and hasattr(font_cls, "_layout")
            and hasattr(font_cls, "_render_glyph") and hasattr(font_cls, "_set_transform")
            and hasattr(backend_agg, "RenderMode"))


class _CachedRenderer(backend_agg.RendererAgg):
    """Agg's renderer with its plain text (not mathtext, not TeX) drawn from caches.

    Matplotlib lays out each string (``FT2Font._layout``, about 30 us a character) and renders
    each glyph (``_render_glyph``) at its 1/64-pixel position on every draw; the paper's figures
    draw the same tick labels, titles and glyphs again and again. Here a string's layout is kept
    per (font, size, dpi, string, hinting, features, language), and a glyph's bitmap per (font,
    size, dpi, glyph, transform, position modulo one pixel): FreeType renders a glyph moved by
    whole pixels as the same bitmap moved by whole pixels, so the pixels drawn are the ones
    matplotlib draws (tests/test_plots.py compares them with plain ``savefig``).
    """

    def draw_text(self, gc, x, y, s, prop, angle, ismath=False, mtext=None):
        if ismath:
            return super().draw_text(gc, x, y, s, prop, angle, ismath, mtext)
        flags = backend_agg.get_hinting_flag()
        features = mtext.get_fontfeatures() if mtext is not None else None
        language = mtext.get_language() if mtext is not None else None
        size = prop.get_size_in_points()
        key = (_font_files(prop), size, self.dpi, s, flags, features, language)
        lay = TEXT_CACHE["layout"]
        items = lay.get(key)
        laid = None

        def layout():                 # the glyphs with the FT2Font objects that render them
            font = self._prepare_font(prop)
            laid = font._layout(s, flags=flags, features=features, language=language)  # mpl 3.11 API
            return [(i.ft_object, i.glyph_index, i.x, i.y) for i in laid]
        if items is None:
            laid = layout()
            items = [((f.fname, f.face_index), g, gx, gy) for f, g, gx, gy in laid]
            if len(lay) < _TEXT_CACHE_MAX:
                lay[key] = items
        self._draw_cached_glyphs(gc, x, y, angle, size, flags, items, laid or layout)

    def get_text_width_height_descent(self, s, prop, ismath):
        # matplotlib keeps these per renderer (text._get_text_metrics_with_cache), i.e. per
        # figure; the figures share most strings and fonts
        if ismath:
            return super().get_text_width_height_descent(s, prop, ismath)
        key = (_font_files(prop), prop.get_size_in_points(), self.dpi, s,
               backend_agg.get_hinting_flag())
        metrics = TEXT_CACHE["metrics"]
        hit = metrics.get(key)
        if hit is None:
            hit = super().get_text_width_height_descent(s, prop, ismath)
            if len(metrics) < _TEXT_CACHE_MAX:
                metrics[key] = hit
        return hit

    def _get_font_height_metrics(self, prop):
        """(ascent, descent, line gap) of the font of `prop` at this dpi, px: what
        ``Text._get_layout`` computes from the font's OS/2 or hhea table when a renderer does
        not say (it asks renderers with this method), once per font instead of per layout."""
        key = (_font_files(prop), prop.get_size_in_points(), self.dpi)
        heights = TEXT_CACHE["heights"]
        hit = heights.get(key)
        if hit is None:
            hit = None, None, None                # matplotlib measures "lp" instead
            font = font_manager.get_font(
                font_manager.fontManager._find_fonts_by_props(prop))   # as text._get_layout
            for table_name, gap_key, ascent_key, descent_key in (
                    ("OS/2", "sTypoLineGap", "sTypoAscender", "sTypoDescender"),
                    ("hhea", "lineGap", "ascent", "descent")):           # as text._get_layout
                table = font.get_sfnt_table(table_name)
                if table is None:
                    continue
                scale = (1 / font.get_sfnt_table("head")["unitsPerEm"]
                         * prop.get_size_in_points() * self.dpi / 72)
                hit = (table[ascent_key] * scale, -table[descent_key] * scale,
                       table[gap_key] * scale)
                break
            if len(heights) < _TEXT_CACHE_MAX:
                heights[key] = hit
        return hit

    def _draw_cached_glyphs(self, gc, x, y, angle, size, flags, items, fonts):
        # as RendererAgg._draw_text_glyphs_and_boxes (no boxes, slant 0, extend 1). `items`:
        # (font file, glyph, dx, dy); `fonts`: those glyphs with their FT2Font objects, or the
        # function that lays the string out again to get them (a layout from the disk copy or
        # from the parent process names its fonts only), called at the first glyph not cached
        cos = math.cos(math.radians(angle))
        sin = math.sin(math.radians(angle))
        matrix = (0x10000 * np.array([[cos, -sin], [sin, cos]])).round().astype(int)
        mkey = tuple(matrix.ravel().tolist())
        aa = bool(gc.get_antialiased())
        mode = backend_agg.RenderMode.NORMAL if aa else backend_agg.RenderMode.MONO
        glyphs = TEXT_CACHE["glyph"]
        height = self.height
        for k, (fid, glyph_index, dx, dy) in enumerate(items):
            px = round(0x40 * (x + dx * cos - dy * sin))
            py = round(0x40 * (height - y + dx * sin + dy * cos))
            qx, rx = divmod(px, 0x40)
            qy, ry = divmod(py, 0x40)
            key = (fid, size, self.dpi, glyph_index, mkey, rx, ry, flags, aa)
            hit = glyphs.get(key)
            if hit is None:
                if callable(fonts):
                    fonts = fonts()
                font = fonts[k][0]
                font.set_size(size, self.dpi)
                font._set_transform(matrix, [rx, ry])           # as RendererAgg does
                bitmap = font._render_glyph(glyph_index, flags, mode)  # as RendererAgg does
                buffer = np.array(bitmap.buffer)        # a copy: FreeType reuses its slot
                if not aa:
                    buffer *= 0xff
                hit = (buffer, bitmap.left, bitmap.top)
                if len(glyphs) < _TEXT_CACHE_MAX:
                    glyphs[key] = hit
            buffer, left, top = hit
            self._renderer.draw_text_image(buffer, left + qx, int(height) - (top + qy)
                                           + buffer.shape[0], 0, gc)


class _CachedCanvas(backend_agg.FigureCanvasAgg):
    """FigureCanvasAgg drawing with _CachedRenderer (a figure keeps its pyplot manager)."""

    def get_renderer(self):
        w, h = self.get_width_height(physical=True)
        key = w, h, self.figure.dpi
        if self._lastKey != key:
            self.renderer = _CachedRenderer(w, h, self.figure.dpi)
            self._lastKey = key
        return self.renderer


_CACHED_TEXT = _text_cache_usable()


def _text_cache_path():
    return cache_dir() / "text" / TEXT_CACHE_FILE


def _text_stamp():
    """What the cached layouts, metrics and bitmaps depend on besides their keys (which name
    the font files, sizes, dpi, strings, hinting flags, angles and antialiasing)."""
    rc = matplotlib.rcParams
    return (1, matplotlib.__version__, getattr(ft2font, "__freetype_version__", None),
            rc["text.hinting_factor"], rc["text.kerning_factor"])


def _entry_fonts(entries):
    """The font files named by text-cache entries ({kind: {key: value}})."""
    files = set()
    for key in entries["layout"]:
        files.update(p for p, _ in key[0])
    for items in entries["layout"].values():
        files.update(fid[0] for fid, *_ in items)
    for key in entries["glyph"]:
        files.add(key[0][0])
    for kind in ("metrics", "heights"):
        for key in entries[kind]:
            files.update(p for p, _ in key[0])
    return files


def _font_stats(files):
    out = {}
    for path in files:
        st = os.stat(path)
        out[path] = (st.st_size, st.st_mtime_ns)
    return out


# the disk copy is core.io.framed: this line, the payload's sha256, the payload (a pickle); a
# flipped bit in a glyph's bitmap would unpickle fine and draw a wrong pixel, so unframed refuses it
_TEXT_MAGIC = b"nwmr-cosim text cache 1\n"


def _read_text_cache(path):
    """The entries of the disk copy at `path` ({kind: {key: value}}, glyph bitmaps as
    (bytes, rows, columns, left, top)), or None when it is missing, unreadable, damaged (its
    sha256), of another matplotlib, FreeType or text setting, or names a font file that
    changed since."""
    try:
        with open(path, "rb") as fh:
            payload = unframed(_TEXT_MAGIC, fh.read())
        if payload is None:
            return None
        doc = pickle.loads(payload)
        if doc.get("stamp") != _text_stamp() or _font_stats(doc["fonts"]) != doc["fonts"]:
            return None
        return {kind: dict(doc[kind]) for kind in TEXT_CACHE}
    except Exception:         # noqa: BLE001 - a cache that cannot be read only costs speed
        return None


def load_text_cache():
    """Fill this process's text caches from the disk copy (``cache_dir()/text``) once.

    `paper` and `run` call it before their figure processes fork (``plots.prewarm``), so every
    figure process starts with the text of earlier commands: laying out, measuring and
    rendering the figures' strings was about a fifth of their drawing when each process did it
    again. A missing, unreadable or stale copy (another matplotlib, FreeType, text setting or
    font file) is ignored.
    """
    if not _CACHED_TEXT or _DISK["read"]:
        return
    _DISK["read"] = True
    doc = _read_text_cache(_text_cache_path())
    if doc is None:
        return
    for kind, entries in doc.items():
        cache = TEXT_CACHE[kind]
        for key, value in entries.items():
            if len(cache) >= _TEXT_CACHE_MAX:
                break
            if kind == "glyph":
                data, rows, cols, left, top = value
                # writable, as Agg's draw_text_image asks
                value = (np.frombuffer(bytearray(data), np.uint8).reshape(rows, cols), left, top)
            cache.setdefault(key, value)
            _DISK["known"][kind].add(key)


def save_text_cache():
    """Merge the text entries this process added into the disk copy (under a lock, written
    atomically); nothing is written when it added none. Never raises: a cache that cannot be
    written only costs the next command speed."""
    if not _CACHED_TEXT:
        return
    new = {kind: {k: v for k, v in TEXT_CACHE[kind].items() if k not in _DISK["known"][kind]}
           for kind in TEXT_CACHE}
    if not any(new.values()):
        return
    path = _text_cache_path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path.with_suffix(".lock"), "a") as lock:
            fcntl.flock(lock.fileno(), fcntl.LOCK_EX)         # other commands' figure processes
            merged = _read_text_cache(path) or {kind: {} for kind in TEXT_CACHE}
            for kind, entries in new.items():
                disk = merged[kind]
                for key, value in entries.items():
                    if len(disk) >= _TEXT_CACHE_MAX:
                        break
                    if kind == "glyph":
                        buffer, left, top = value
                        value = (buffer.tobytes(), *buffer.shape, left, top)
                    disk.setdefault(key, value)
            doc = {"stamp": _text_stamp(), "fonts": _font_stats(_entry_fonts(merged)), **merged}
            atomic_write_bytes(path, framed(_TEXT_MAGIC,
                                            pickle.dumps(doc, protocol=pickle.HIGHEST_PROTOCOL)))
    except Exception:         # noqa: BLE001 - a cache that cannot be written only costs speed
        return
    for kind, entries in new.items():
        _DISK["known"][kind].update(entries)


def _memoise_ticks(axes):
    """Make each axis of `axes` compute its ticks and their label boxes once per draw.

    matplotlib 3.11 recomputes an axis's ticks (locator, formatter, every label's text and
    position: ``Axis._update_ticks``) and its tick labels' boxes (``_get_ticklabel_bboxes``)
    each time the draw asks: for the axis itself, its spine's extent, its label's and the
    axes title's positions, four times per axis in these figures. Within one draw nothing
    they depend on changes but the view limits and the axes' box (``apply_aspect``), which
    key the memo, so the repeats return what the first call did. Returns the undo."""
    memo = {}
    patched = []

    def memoised(axis, name, key_of):
        method = getattr(axis, name)

        def once(*a):
            key = (name, axis, tuple(axis.get_view_interval()), axis.axes.bbox.bounds,
                   *key_of(*a))
            hit = memo.get(key)
            if hit is None:
                hit = memo[key] = method(*a)
            return hit
        setattr(axis, name, once)             # an instance attribute: this figure's axes only
        patched.append((axis, name))

    for ax in axes:
        for axis in getattr(ax, "_axis_map", {}).values():     # an Axes' x and y axes
            memoised(axis, "_update_ticks", lambda: ())
            memoised(axis, "_get_ticklabel_bboxes",
                     lambda ticks, renderer: (tuple(map(id, ticks)), id(renderer)))

    def undo():
        for axis, name in patched:
            delattr(axis, name)
        memo.clear()
    return undo


def _ticks_memo_usable(version=matplotlib.__version__):
    """Whether Axis has the two methods _memoise_ticks wraps, in a release checked against."""
    return (_release(version) in TEXT_CACHE_RELEASES
            and all(hasattr(maxis.Axis, n) for n in ("_update_ticks", "_get_ticklabel_bboxes")))


_MEMO_TICKS = _ticks_memo_usable()


def png_bytes(fig, dpi=DPI):
    """The PNG file of `fig` at `dpi`: the pixels ``fig.savefig(format="png", dpi=dpi)`` writes
    (with path.simplify_threshold 1.0), text drawn from this process's caches when matplotlib's
    text path allows it (``_CachedRenderer``), each axis's ticks computed once per draw
    (``_memoise_ticks``, same release gate), encoded by ``encode_png``.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    dpi : float

    Returns
    -------
    bytes
    """
    canvas = fig.canvas
    if _CACHED_TEXT and not isinstance(canvas, _CachedCanvas):
        canvas = _CachedCanvas(fig)          # becomes fig.canvas; pyplot's manager still closes fig
    elif not isinstance(canvas, backend_agg.FigureCanvasAgg):
        canvas = backend_agg.FigureCanvasAgg(fig)
    # a 1 px simplification threshold (default 1/9 px) halves the drawing time of a chattering
    # 2,000-sample step line whose samples are 3 to a pixel, at an error below one pixel
    with plt.rc_context({"path.simplify_threshold": 1.0}):
        old_dpi, saving = fig.dpi, canvas._is_saving
        if dpi != old_dpi:
            fig.dpi = dpi
        canvas._is_saving = True             # as savefig: animated artists are drawn too
        undo = _memoise_ticks(fig.axes) if _MEMO_TICKS else None
        try:
            canvas.draw()
        finally:
            if undo is not None:
                undo()
            canvas._is_saving = saving
            if fig.dpi != old_dpi:
                fig.dpi = old_dpi
    return encode_png(np.asarray(canvas.buffer_rgba()), dpi)
