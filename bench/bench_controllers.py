"""Per-call cost of each controller's step() in microseconds (timings live here, never in tests).

    python bench/bench_controllers.py [--calls N] [--repeat R] [--only NAME]

On a loaded machine wall-clock figures vary by +-30 %; machine instructions per call do not.
``--only NAME --repeat 1`` runs just one row (NAME: a controller, Circle or FigureEight) so
it can be counted under callgrind, the instructions of N calls being the difference of two
runs:

    valgrind --tool=callgrind --callgrind-out-file=/dev/null python bench/bench_controllers.py \
        --only CKC --repeat 1 --calls 20000        # minus the same with --calls 0

The baseline is measured in the same run: an empty Python function taking the same seven
arguments, and the reference sample alone (Circle.sample). Each figure is the best of R
repeats of N calls over a set of closed-loop-like states (errors of a few cm / 0.1 rad).
"""

import argparse
import random
import sys
import timeit

from nwmr_cosim.controllers import CONTROLLERS, make_controller
from nwmr_cosim.laws.trajectories import Circle, FigureEight


def _states(traj, n, seed=0):
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        t = rng.uniform(0, 20)
        r = traj.sample(t)
        out.append((t, r.x + rng.uniform(-.1, .1), r.y + rng.uniform(-.1, .1),
                    r.phi + rng.uniform(-.2, .2), r.v + rng.uniform(-.1, .1),
                    r.omega + rng.uniform(-.3, .3), r))
    return out


def _per_call(fn, states, calls, repeat):
    def loop():
        for i in range(calls):
            fn(*states[i % len(states)])
    return min(timeit.repeat(loop, number=1, repeat=repeat)) / calls * 1e6


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--only", help="run one row only (a controller, Circle, FigureEight)")
    a = ap.parse_args(argv)
    states = _states(FigureEight(), 256)
    if a.only:
        if a.only in ("Circle", "FigureEight"):
            obj = Circle() if a.only == "Circle" else FigureEight()
            fn = lambda t, *rest: obj.sample(t)          # noqa: E731
        else:
            fn = make_controller(a.only).step
        for i in range(a.calls):
            fn(*states[i % len(states)])
        return

    def empty(t, x, y, phi, v, omega, ref):
        return None

    circle = Circle()
    rows = [("empty function (7 args)", _per_call(empty, states, a.calls, a.repeat)),
            ("Circle.sample", _per_call(lambda t, *rest: circle.sample(t), states, a.calls, a.repeat)),
            ("FigureEight.sample", _per_call(lambda t, *rest, f=FigureEight(): f.sample(t),
                                             states, a.calls, a.repeat))]
    for name in CONTROLLERS:
        c = make_controller(name)
        rows.append((f"{name}.step", _per_call(c.step, states, a.calls, a.repeat)))
        rows.append((f"{name}.step + diagnostics()",
                     _per_call(lambda *s, c=c: (c.step(*s), c.diagnostics()), states, a.calls,
                               a.repeat)))
    base = rows[0][1]
    print(f"Python {sys.version.split()[0]}, best of {a.repeat} x {a.calls} calls")
    print(f"{'call':34s} {'us/call':>9s} {'x empty':>8s}")
    for name, us in rows:
        print(f"{name:34s} {us:9.2f} {us / base:8.1f}")


if __name__ == "__main__":
    main()
