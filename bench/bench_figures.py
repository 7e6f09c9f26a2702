"""CPU and wall time of each figure job of `nwmr-cosim paper`, and of the whole command
(timings live here, never in tests).

    PYTHONPATH=$PWD python bench/bench_figures.py [-o DIR] [--repeat R]
    PYTHONPATH=$PWD python bench/bench_figures.py --command N [--tree DIR ...] [--backend B ...]

Default: runs the paper's 3 x 4 runs and the sliding figures' faster-period runs once (as
`paper` does, beside each other), builds the figures (``plots.prewarm``), then runs each
figure job of ``plots.figure_jobs`` R times in this process (serially) and prints the best
CPU time (process_time: less sensitive to other load on the machine than wall time) and wall
time per figure, and their sums. The first repetition of a job is the one `paper` pays in a
fresh process; later ones reuse the figure. Then, passes alternating: the 9 figures written by
matplotlib's savefig against ``canvas.png_bytes`` (``bench_plain_vs_cached``), one figure's
pixels encoded by Pillow against ``canvas.encode_png`` (``bench_png``), and the 12 runs' CSVs
written with repr per float against ``core.io.atomic_write_csv`` (``bench_csv``), each with
its ratio.

``--command N``: runs ``python -m nwmr_cosim.cli paper -o DIR`` N times from each source tree
given with ``--tree`` (default: this one; several trees alternate, so a before/after pair sees
the same load) and prints wall, user and sys time (the command and its child processes) per
run, best and median, with the 1-minute load average before each run: on a shared 2-core
machine other work inflates wall time, so compare runs taken together. ``--backend``
(repeatable: python, native) alternates the backends too, each (tree, backend) pair in turn in
every round; user + sys is the CPU time of the command and its children (the run workers and
the figure process), which other load inflates far less than wall time. A line per tree then
gives issue 29 item 4's targets: the wall median against 2.0 s (and its ratio to it), and native
/ Python (at most 1); with several trees, a line per later tree and backend gives its CPU and
wall medians over the first tree's.

After the runs, ``--command`` compares every (tree, backend) pair's last output folder with the
first pair's (and with ``--reference DIR``, a folder an earlier `paper` wrote): each PNG decoded
to the same pixels, every other file byte for byte, once the numbers that are times are masked
(wall times in metrics_extra.json and report.md) and the backend's own description is set
aside. It prints one line per pair and exits 1 on any difference.
"""

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time


TARGET_S = 2.0      # issue 29 item 4: `paper` at most 2.0 s of wall time on a quiet 2-core machine


def _one_command(tree, out, backend=None):
    """(wall, user, sys) in s of one `paper` run from source tree `tree`."""
    env = {**os.environ, "PYTHONPATH": tree}
    extra = ["--backend", backend] if backend else []
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "paper", "-o", out, *extra], cwd=tree,
                   env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, after.ru_utime - before.ru_utime, after.ru_stime - before.ru_stime


_TIMES = re.compile(r"(wall time )[0-9.]+( s)|(\| ok \| )[0-9.]+( \|)$", re.M)


def _timeless(name, data):
    """A result file's bytes with the numbers that are times (and the backend's text) masked."""
    if name == "metrics_extra.json":
        def drop(o):
            if isinstance(o, dict):
                return {k: drop(v) for k, v in o.items()
                        if "wall_time" not in k and k != "controller_backend"}
            return [drop(v) for v in o] if isinstance(o, list) else o
        return json.dumps(drop(json.loads(data)), sort_keys=True).encode()
    if name == "report.md":
        text = _TIMES.sub(lambda m: "".join(g for g in m.groups("") if not g[:1].isdigit()),
                          data.decode())
        return "\n".join(ln for ln in text.splitlines()
                         if not ln.startswith("Controller backend:")).encode()
    return data


def compare_outputs(a, b):
    """Differences between two `paper` output folders: file names, decoded PNG pixels, and
    the other files' bytes with times masked (``_timeless``); [] when they are the same."""
    import numpy as np
    from PIL import Image

    def files(d):
        return sorted(f for f in os.listdir(d) if not f.startswith("."))
    problems = []
    if files(a) != files(b):
        problems.append(f"file names differ: {sorted(set(files(a)) ^ set(files(b)))}")
    for f in sorted(set(files(a)) & set(files(b))):
        pa, pb = os.path.join(a, f), os.path.join(b, f)
        if f.endswith(".png"):
            with Image.open(pa) as ia, Image.open(pb) as ib:
                same = ia.mode == ib.mode and np.array_equal(np.asarray(ia), np.asarray(ib))
            if not same:
                problems.append(f"{f}: pixels differ")
        else:
            with open(pa, "rb") as fa, open(pb, "rb") as fb:
                if _timeless(f, fa.read()) != _timeless(f, fb.read()):
                    problems.append(f"{f}: bytes differ")
    return problems


def bench_command(trees, n, out, backends=(None,), reference=None):
    """Print per-run and best/median wall, user, sys of `paper` for each tree and backend,
    then compare their outputs (``compare_outputs``); returns the number of differing pairs."""
    keys = [(t, b) for t in trees for b in backends]
    rows = {k: [] for k in keys}
    for i in range(n):
        for k in keys:
            t, b = k
            load = os.getloadavg()[0]
            w, u, s = _one_command(t, os.path.join(out, f"paper_{keys.index(k)}"), b)
            rows[k].append((w, u, s))
            print(f"{t} [{b or 'default'}]: run {i + 1}: {w:.2f} s wall, {u:.2f} s user, "
                  f"{s:.2f} s sys (load average {load:.2f})", flush=True)
    for (t, b), r in rows.items():
        w, u, s = zip(*r)
        cpu = [a + c for a, c in zip(u, s)]
        print(f"{t} [{b or 'default'}]: wall best {min(w):.2f} median {statistics.median(w):.2f} "
              f"s; user best {min(u):.2f} median {statistics.median(u):.2f} s; user+sys best "
              f"{min(cpu):.2f} median {statistics.median(cpu):.2f} s; {len(r)} runs, "
              f"{os.cpu_count()} CPUs")
    for t in trees:                  # issue 29 item 4's targets, per tree
        med = {b: statistics.median(w for w, _, _ in rows[(t, b)]) for b in backends}
        line = "; ".join(f"[{b or 'default'}] wall median {m:.2f} s = {m / TARGET_S:.2f} x the "
                         f"{TARGET_S:.1f} s target ({'within' if m <= TARGET_S else 'over'})"
                         for b, m in med.items())
        if "python" in med and "native" in med:
            r = med["native"] / med["python"]
            line += (f"; native / python wall median {r:.2f} "
                     f"({'native not slower' if r <= 1.0 else 'native slower'})")
        print(f"target, {t}: {line}")
    if len(trees) > 1:               # each tree against the first, taken in the same rounds
        for t in trees[1:]:
            for b in backends:
                now, then = rows[(t, b)], rows[(trees[0], b)]
                cpu = [statistics.median(u + s for _, u, s in r) for r in (now, then)]
                wall = [statistics.median(w for w, _, _ in r) for r in (now, then)]
                print(f"ratio, {t} / {trees[0]} [{b or 'default'}]: user+sys median "
                      f"{cpu[0] / cpu[1]:.2f}, wall median {wall[0] / wall[1]:.2f}")
    dirs = [os.path.join(out, f"paper_{i}") for i in range(len(keys))]
    first = reference or dirs[0]
    bad = 0
    for (t, b), d in zip(keys, dirs):
        if d == first:
            continue
        problems = compare_outputs(first, d)
        bad += bool(problems)
        print(f"outputs of {t} [{b or 'default'}] against {first}: "
              + ("; ".join(problems) if problems else "same pixels in every PNG, same files"))
    return bad


def bench_jobs(out, repeat):
    t0 = time.perf_counter()
    from nwmr_cosim.paper import study as paper
    from nwmr_cosim.paper import figures as plots
    t_import = time.perf_counter() - t0
    from nwmr_cosim.paper.sliding_runs import faster_scenarios
    scs = paper.paper_scenarios()
    res = paper.run_scenarios(scs)
    c0, w0 = time.process_time(), time.perf_counter()
    faster = paper.run_scenarios([], extra=faster_scenarios(scs))
    t_fast = time.process_time() - c0, time.perf_counter() - w0
    c0, w0 = time.process_time(), time.perf_counter()
    plots.prewarm(scs, paper_mode=True)
    t_pre = time.process_time() - c0, time.perf_counter() - w0
    jobs = plots.figure_jobs(out, scs, res, paper_mode=True, faster=faster)
    rows = []
    for j in jobs:
        best_c = best_w = float("inf")
        for _ in range(max(1, repeat)):
            c0, w0 = time.process_time(), time.perf_counter()
            path = j()
            best_c = min(best_c, time.process_time() - c0)
            best_w = min(best_w, time.perf_counter() - w0)
        rows.append((os.path.basename(path), best_c, best_w))
    print(f"import nwmr_cosim.paper.study + plots (matplotlib): {t_import:.3f} s wall")
    print(f"faster-period runs of the sliding figures: {t_fast[0]:.3f} s cpu, {t_fast[1]:.3f} s "
          f"wall; plots.prewarm: {t_pre[0]:.3f} s cpu, {t_pre[1]:.3f} s wall")
    print(f"{'figure':34s} {'cpu (s)':>8s} {'wall (s)':>8s}")
    for name, c, w in rows:
        print(f"{name:34s} {c:8.3f} {w:8.3f}")
    print(f"{'sum':34s} {sum(r[1] for r in rows):8.3f} {sum(r[2] for r in rows):8.3f}")
    bench_plain_vs_cached(plots, jobs, repeat)
    bench_png(path)
    bench_csv(out, res, repeat)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")


def bench_plain_vs_cached(plots, jobs, repeat):
    """CPU of the 9 figure jobs written as matplotlib writes them (its Agg canvas and text
    path, savefig's Pillow encoder at compress_level 1) against canvas.png_bytes (text from
    the caches, emptied before each pass, as in a fresh figure process), passes alternating."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from nwmr_cosim.paper import canvas

    def plain(fig, outdir, name):
        FigureCanvasAgg(fig)
        with plots.plt.rc_context({"path.simplify_threshold": 1.0}):
            fig.savefig(io.BytesIO(), format="png", dpi=plots.DPI, pil_kwargs={"compress_level": 1})
        return name

    def cached(fig, outdir, name):
        canvas.png_bytes(fig, plots.DPI)
        return name
    real, cpu = plots._save, {"plain": [], "cached": []}
    try:
        for _ in range(max(1, repeat)):
            for name, save in (("plain", plain), ("cached", cached)):
                plots._save = save
                for v in canvas.TEXT_CACHE.values():
                    v.clear()
                c0 = time.process_time()
                for j in jobs:
                    j()
                cpu[name].append(time.process_time() - c0)
    finally:
        plots._save = real
    p, c = min(cpu["plain"]), min(cpu["cached"])
    print(f"9 figures, best of {len(cpu['plain'])} alternating passes: matplotlib's savefig "
          f"{p:.3f} s cpu, canvas.png_bytes {c:.3f} s cpu: ratio {c / p:.2f}")


def bench_png(path):
    """Encoding time and size of one figure's pixels: Pillow (savefig's encoder, level 1)
    against canvas.encode_png (rows unfiltered, zlib level 1); both decode to the same pixels."""
    import io

    import numpy as np
    from PIL import Image

    from nwmr_cosim.paper import canvas
    with Image.open(path) as im:
        rgba = np.asarray(im.convert("RGBA"))

    def pil():
        b = io.BytesIO()
        Image.fromarray(rgba).save(b, format="png", compress_level=1)
        return b.getvalue()

    def ours():
        return canvas.encode_png(rgba, 100)
    best = {}
    for _ in range(5):
        for f in (pil, ours):
            c0 = time.process_time()
            data = f()
            best[f] = min(best.get(f, (1e9,))[0], time.process_time() - c0), len(data)
    with Image.open(io.BytesIO(ours())) as im:
        assert np.array_equal(np.asarray(im), rgba)
    (tp, sp), (to, so) = best[pil], best[ours]
    print(f"PNG of {os.path.basename(path)} ({rgba.shape[1]} x {rgba.shape[0]}): Pillow level 1 "
          f"{1e3 * tp:.1f} ms cpu, {sp} bytes; encode_png {1e3 * to:.1f} ms cpu, {so} bytes")


def bench_csv(out, results, repeat):
    """CPU of the 12 runs' CSVs (what `paper` writes, 46 columns x 2,001 rows each) written
    with Python's repr per float (the writer before orjson) against core.io.atomic_write_csv
    (orjson where its text is repr's), passes alternating; the files are compared byte for
    byte."""
    import numpy as np

    from nwmr_cosim.core import io as cio

    def plain(path, header, cols):
        cols = [np.asarray(c, dtype=float) for c in cols]
        rows = zip(*[c.tolist() for c in cols])
        text = ",".join(header) + "\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows)
        return cio.atomic_write_bytes(path, text.encode())

    runs = [(f"{s}_{c}", r.columns()) for s, rs in results.items() for c, r in rs.items()]
    cpu = {"repr": [], "core.io": []}
    for _ in range(max(1, repeat)):
        for name, write in (("repr", plain), ("core.io", cio.atomic_write_csv)):
            c0 = time.process_time()
            for run, (header, cols) in runs:
                write(os.path.join(out, f"{run}.{name}.csv"), header, cols)
            cpu[name].append(time.process_time() - c0)
    same = all(open(os.path.join(out, f"{r}.repr.csv"), "rb").read()
               == open(os.path.join(out, f"{r}.core.io.csv"), "rb").read() for r, _ in runs)
    p, c = min(cpu["repr"]), min(cpu["core.io"])
    print(f"{len(runs)} run CSVs, best of {len(cpu['repr'])} alternating passes: repr per float "
          f"{p:.3f} s cpu, core.io.atomic_write_csv {c:.3f} s cpu: ratio {c / p:.2f}; "
          f"{'the same bytes' if same else 'BYTES DIFFER'}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=None)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--command", type=int, default=0, metavar="N",
                    help="time the whole `paper` command N times instead")
    ap.add_argument("--tree", action="append", default=None,
                    help="source tree to run `paper` from (repeatable; default: this one)")
    ap.add_argument("--reference", default=None, metavar="DIR",
                    help="with --command: compare every output folder with this one as well")
    ap.add_argument("--backend", action="append", default=None, choices=("python", "native"),
                    help="--backend of `paper` (repeatable, alternating; default: its default)")
    args = ap.parse_args(argv)
    out = args.output or tempfile.mkdtemp(prefix="bench_figures_")
    os.makedirs(out, exist_ok=True)
    if args.command:
        here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        bad = bench_command([os.path.abspath(t) for t in (args.tree or [here])], args.command,
                            out, tuple(args.backend or [None]), reference=args.reference)
        return 1 if bad else 0
    else:
        bench_jobs(out, args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
