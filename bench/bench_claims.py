"""Wall time of the default claims map (issue 13: target under 60 s on 2 workers).

    python bench/bench_claims.py [--workers 2] [--repeat 1] [--keep DIR]

Times `run_claims(ClaimsGrid(), DIR, workers=K)` end to end, as `nwmr-cosim claims` does it:
the dask LocalCluster start-up and the workers' imports and FMU loads, the 240 runs (4 periods
x 2 sensing x 3 experiments x (CKC + RSMKC + 4 varrho x (CSMDC + AFNTSMDC))), the record
store, claims.json, claims_metrics.json, claims.md and the four heat maps. Also printed: the
sum of the runs' own wall times and CPU times (the simulation work: the CPU sum is what
the machine's load does not change; divided by K, plus the start-up, it is the wall time an
idle machine would give) and the time from the first submission to the last record (claims_run.json).
Best of --repeat. Other load on the machine shows up as noise: print `uptime` beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nwmr_cosim.claims.grid import ClaimsGrid  # noqa: E402

from nwmr_cosim.claims.map import run_claims


def once(workers, outdir):
    t0 = time.perf_counter()
    outcome = run_claims(ClaimsGrid(), outdir, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    recs = [json.loads(x) for x in (Path(outdir) / "runs.jsonl").read_text().splitlines()]
    return {"wall_s": wall, "runs": len(recs), "lost": len(outcome.lost),
            "failed": sum(r["status"] != "ok" for r in recs),
            "sum_run_wall_s": sum(r["wall_time_s"] for r in recs),
            "sum_run_cpu_s": sum(r["cpu_time_s"] for r in recs),
            "execute_s": outcome.info["elapsed_s"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--keep", default=None, help="write the last map into this directory")
    a = ap.parse_args(argv)
    print(f"load average before: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} "
          f"{os.getloadavg()[2]:.2f}; {os.cpu_count()} CPUs")
    best = None
    for k in range(a.repeat):
        if a.keep and k == a.repeat - 1:
            import shutil
            shutil.rmtree(a.keep, ignore_errors=True)
            r = once(a.workers, a.keep)
        else:
            with tempfile.TemporaryDirectory() as d:
                r = once(a.workers, d)
        print(f"repeat {k + 1}: wall {r['wall_s']:.1f} s for {r['runs']} runs ({r['failed']} failed, "
              f"{r['lost']} lost); runs' own time summed {r['sum_run_wall_s']:.1f} s wall, "
              f"{r['sum_run_cpu_s']:.1f} s CPU; "
              f"submission to last record {r['execute_s']:.1f} s")
        best = r if best is None or r["wall_s"] < best["wall_s"] else best
    print(f"best wall time, default grid on {a.workers} workers: {best['wall_s']:.1f} s "
          f"(target < 60 s); load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
