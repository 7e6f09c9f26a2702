"""Every speed figure in the docs (docs/*.md, README.md) names the bench script that measured
it and the date of that run, beside it (issue 29 item 6): "(bench/bench_sweep.py, 2026-12-22)".

A speed figure is a measured time or rate of this code: microseconds or milliseconds per step,
run, task or call, runs/s, seconds of wall or CPU time, a speed-up ratio such as 1.8x. Physical
quantities (m, rad, N.m, kg, Hz, seconds of simulated time, periods such as 10 ms, tolerances)
are not: the patterns below need a rate's denominator or the words wall / CPU, and a ratio is
a number glued to "x" (grid sizes and pixel sizes are written "4 x 4", "1100 x 850").

"Beside it" is the figure's block: its paragraph, its list item (continuation lines and nested
items included) or its table row; a table row may rely on the table's
caption, the paragraph right above the table.
"""

import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NUM = r"(?<![\w.])~?\d+(?:\.\d+)?"
# one alternative per kind of speed figure; each needs a number before its unit
SPEED = re.compile("|".join([
    NUM + r"\s?(?:us|µs|ns)\b",                                   # 2.17 us, 0.45 us per call
    NUM + r"\s?ms(?:/|\s(?:per|a|an|each)\s)(?:step|run|task|call|batch|figure|file)\b",
    NUM + r"\s?(?:ms|s)\s(?:of\s)?(?:wall|cpu|CPU)\b",             # 2.86 s wall, 4.9 s of CPU
    NUM + r"\s?(?:ms|s)\s(?:wall|cpu|CPU)[ -]time\b",
    # "Wall time (...): 15.6 s", "CPU time ... 4.9 s": the number within the sentence after
    r"\b(?:[Ww]all|CPU|cpu)[ -]time\b[^;]{0,160}?" + NUM + r"\s?s\b",
    NUM + r"\s(?:runs|steps|samples|tasks|calls)(?:/s|\sper\ssecond|\sa\ssecond)\b",
    NUM + r"\s(?:runs|steps|samples|tasks)\s(?:in|took)\s(?:about\s)?" + NUM + r"\s?(?:ms|s|min)\b",
    NUM + r"x(?![\w.])",                                          # 1.8x, 3x (not 4 x 4, 0x1F)
]))
BENCH = re.compile(r"\bbench/([\w.-]+\.(?:py|c))\b")
DATE = re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b")


def doc_files():
    docs = os.path.join(ROOT, "docs")
    return [os.path.join(ROOT, "README.md")] + sorted(
        os.path.join(docs, f) for f in os.listdir(docs) if f.endswith(".md"))


def blocks(text):
    """(first line number, text of the block, text of its context) of a markdown file: each
    paragraph, top-level list item (with its nested items) and table row; the context is the block itself, for a table row
    also the caption paragraph above its table. Fenced code is a block per fence."""
    lines = text.splitlines()
    out, cur, start, caption, prev_para, fence = [], [], 0, "", "", False

    def flush():
        nonlocal cur, prev_para
        if cur:
            body = "\n".join(cur)
            out.append((start + 1, body, body))
            prev_para = body
        cur = []

    for i, line in enumerate(lines):
        s = line.strip()
        if s.startswith("```"):
            if fence:
                cur.append(line)
                flush()
                fence = False
                continue
            flush()
            fence, start = True, i
            cur = [line]
            continue
        if fence:
            cur.append(line)
            continue
        if not s:
            flush()
            caption = ""
            continue
        if s.startswith("|"):
            if not caption:
                flush()
                caption = prev_para or " "
            out.append((i + 1, line, line + "\n" + caption))
            continue
        if caption:              # text right after a table starts a new paragraph
            caption = ""
        # a top-level list item starts a block; a nested one belongs to its parent's
        if re.match(r"(?:[-*+]|\d+[.)])\s", line) or s.startswith("#"):
            flush()
            start = i
        elif not cur:
            start = i
        cur.append(line)
    flush()
    return out


def speed_figures(text):
    """[(line, figure, context)] of every speed figure of a markdown text."""
    found = []
    for line, body, context in blocks(text):
        for m in SPEED.finditer(body):
            found.append((line + body[:m.start()].count("\n"), m.group(0).strip(), context))
    return found


def unsourced(path):
    """The speed figures of one doc without an existing bench script and a date beside them."""
    bad = []
    for line, fig, context in speed_figures(open(path, encoding="utf-8").read()):
        benches = [b for b in BENCH.findall(context)
                   if os.path.exists(os.path.join(ROOT, "bench", b))]
        if not benches or not DATE.search(context):
            bad.append(f"{os.path.relpath(path, ROOT)}:{line}: {fig!r} "
                       + ("names no bench script" if not benches else "has no date"))
    return bad


def test_every_speed_figure_names_its_bench_and_date():
    bad = [b for p in doc_files() for b in unsourced(p)]
    assert not bad, ("speed figures without '(bench/<script>, YYYY-MM-DD)' beside them "
                     "(re-measure with the bench, or remove):\n" + "\n".join(bad))


@pytest.mark.parametrize("text", [
    "AFNTSMDC takes 3.62 us/step.", "a ctypes call costs ~0.45 us here",
    "142 runs/s against 239", "2.86 s wall with Python", "took 4.9 s of CPU",
    "native 1.21x", "two workers give 1.8x one worker's", "about 1.4 ms a run",
    "2.5 ms per task", "c_s = 5.3 ms/task", "240 runs in 91 s",
    "0.05 s of wall time in the C host", "160 runs per second",
    "Wall time (bench/bench_claims.py: default grid, 2 workers): 15.6 s at a load of 1.2",
])
def test_speed_figures_are_caught(text):
    assert speed_figures(text), text


@pytest.mark.parametrize("text", [
    "radius 0.6 m, omega 0.7 rad/s", "tau_R 1.2 N.m", "mass 12 kg", "a 100 Hz encoder",
    "a 20 s run", "period T = 0.01 s (10 ms per sample of simulated time)",
    "the 10 ms sample", "rtol 1e-9, atol 1e-12", "4 x 4 x 2 = 32 points", "1100 x 850 pixels",
    "settling time 0.684 s which is 788% faster", "the 11-18 s window", "0x1F", "the 5 ms GIL "
    "switch interval", "| `dt` | s | 0.01 |",
])
def test_physical_quantities_are_not_speed_figures(text):
    assert not speed_figures(text), text


def test_a_figure_relies_on_its_own_block_or_its_tables_caption(tmp_path):
    doc = ("Speed (bench/bench_native.py, 2026-12-22):\n\n"
           "An unrelated paragraph says 3.1 us per step.\n\n"
           "Table (bench/bench_closed_loop.py, 2026-12-22):\n\n"
           "| path | us/step |\n|---|---|\n| C | 2.19 us |\n\n"
           "- item with 59 runs/s (bench/bench_sweep.py, 2026-12-22)\n"
           "  - nested in it: 2.2 us\n"
           "- item with 100 runs/s alone\n\n"
           "| orphan | 1.5x |\n\n"
           "Named bench, no date: 7.3 us (bench/bench_native.py).\n\n"
           "A bench that does not exist: 7.3 us (bench/bench_nothing.py, 2026-12-22).\n")
    p = tmp_path / "doc.md"
    p.write_text(doc)
    bad = unsourced(str(p))
    assert [b.split(": ", 1)[1] for b in bad] == [
        "'3.1 us' names no bench script", "'100 runs/s' names no bench script",
        "'1.5x' names no bench script", "'7.3 us' has no date",
        "'7.3 us' names no bench script"], bad
