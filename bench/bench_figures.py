"""CPU and wall time of each figure job of `nwmr-cosim paper` (timings live here, never in tests).

    PYTHONPATH=$PWD python bench/bench_figures.py [-o DIR] [--repeat R]

Runs the paper's 3 x 4 runs once, then each figure job of ``plots.figure_jobs`` R times in this
process (serially) and prints the best CPU time (process_time: less sensitive to other load on
the machine than wall time) and wall time per figure, and their sums. The sliding-variable jobs
include their faster-period simulations.
"""

import argparse
import os
import sys
import tempfile
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=None)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    from nwmr_cosim import paper, plots
    t_import = time.perf_counter() - t0
    out = args.output or tempfile.mkdtemp(prefix="bench_figures_")
    os.makedirs(out, exist_ok=True)
    scs = paper.paper_scenarios()
    res = paper.run_scenarios(scs)
    jobs = plots.figure_jobs(out, scs, res, paper_mode=True)
    rows = []
    for j in jobs:
        best_c = best_w = float("inf")
        for _ in range(max(1, args.repeat)):
            c0, w0 = time.process_time(), time.perf_counter()
            path = j()
            best_c = min(best_c, time.process_time() - c0)
            best_w = min(best_w, time.perf_counter() - w0)
        rows.append((os.path.basename(path), best_c, best_w))
    print(f"import nwmr_cosim.paper + plots (matplotlib): {t_import:.3f} s wall")
    print(f"{'figure':34s} {'cpu (s)':>8s} {'wall (s)':>8s}")
    for name, c, w in rows:
        print(f"{name:34s} {c:8.3f} {w:8.3f}")
    print(f"{'sum':34s} {sum(r[1] for r in rows):8.3f} {sum(r[2] for r in rows):8.3f}")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
