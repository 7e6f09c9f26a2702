"""Tasks of a study (issue 29): how many samples (or runs) a task carries, sized from the run
times measured so far so that the scheduler's cost per task stays small and every worker still
gets several tasks (docs/sweep.md, "Tasks, batches and efficiency"). The sweep's executors
(``montecarlo.execute``) and the claims map (``claims.map``) size their batches here.
"""

from __future__ import annotations

import math

__all__ = ["BatchSizer", "take", "run_seconds", "TASK_SECONDS", "TASKS_PER_WORKER", "MIN_TASK_SECONDS",
           "SEQUENTIAL_BATCH_SECONDS", "SCHEDULER_TASK_S"]


# The work one task carries (issue 29): the scheduler's cost per task (SCHEDULER_TASK_S below,
# bench/bench_studies.py --workers, docs/sweep.md) must stay well under 5 % of it, and each
# worker must still get several tasks so none waits at the end.
TASK_SECONDS = 0.25        # s of runs a task aims at, at least
# Towards the end tasks shrink (guided self-scheduling): a task takes at most 1 / (TASKS_PER_WORKER
# x workers) of what is left, so the workers end together; but never less than MIN_TASK_SECONDS
# of runs, where a task's own cost (the scheduler, the main process's handling of its result,
# the worker's identity check: 5-10 ms here) would eat the work. With 4 and no floor a study of
# 80 native samples on 2 workers ended in 15 tasks of one sample, 33 tasks in all, and a model
# of it (tasks of own cost o = 10 ms, bench/bench_studies.py --workers) gives 1.74x for 2
# workers against 1 (1.72x measured, 2026-12-22); with 2 and 50 ms: 18 tasks, 1.85x (issue 29)
TASKS_PER_WORKER = 2
MIN_TASK_SECONDS = 0.05
# In this process a batch costs only its fsync (0.5-6 ms on this machine, shared disk) and
# is what a crash of the machine may lose (a kill loses nothing written): 1 s of runs keeps
# the fsyncs under 1 % of the work (they were 2-5 % of a short sweep with 0.25 s batches)
SEQUENTIAL_BATCH_SECONDS = 1.0
# s of the scheduler's time per task with many in flight (bench/bench_studies.py --workers:
# 3.48 ms on this 2-core machine, quiet, 2026-12-22 02:01): one scheduler serves W workers,
# so a task of tau s keeps it busy a fraction W x SCHEDULER_TASK_S / tau; tasks aim at twice
# that, so that it is at most half busy (docs/sweep.md, "Tasks, batches and efficiency")
SCHEDULER_TASK_S = 0.0035


class BatchSizer:
    """Sizes tasks from the measured run times: until a sample has been timed, one sample a
    task; then the fewest samples that take at least ``target_s``, at most ``remaining / (per_worker x
    workers)`` (rounded up) so that the workers end together, but never fewer than take
    ``MIN_TASK_SECONDS``. The items may be samples, runs, or any unit of work (claims sizes its
    tasks in steps of runs, whose costs differ tenfold).

    Parameters
    ----------
    total : int
        Samples (or runs) to do.
    workers : int
        Workers that share them (0 or 1: one process).
    target_s : float or None
        s of run time a task aims at (None: ``TASK_SECONDS``, or ``2 x workers x
        SCHEDULER_TASK_S`` when longer: the scheduler at most half busy).
    per_worker : int or None
        Tasks left per worker at least (None: ``TASKS_PER_WORKER``; 0: no such limit).
    """

    def __init__(self, total, workers, target_s=None, per_worker=None):
        self.left = int(total)
        self.workers = max(1, int(workers))
        self.target_s = float(max(TASK_SECONDS, 2.0 * self.workers * SCHEDULER_TASK_S)
                              if target_s is None else target_s)
        self.per_worker = int(TASKS_PER_WORKER if per_worker is None else per_worker)
        self.items = 0
        self.seconds = 0.0

    def observe(self, items, seconds):
        """items done in `seconds` of run time (the rows' wall times, not the queueing)."""
        self.items += int(items)
        self.seconds += max(0.0, float(seconds))

    def next(self):
        """The size of the next task (>= 1), taken from what is left."""
        if self.left <= 0:
            return 0
        if not self.items or self.seconds <= 0.0:
            n = 1
        else:
            per_item = self.seconds / self.items
            # at least target_s (rounded up: a Python sample of 0.13 s made tasks of one sample,
            # 0.13 s, where this process's 8-11 ms a task was 6-8 % of the work; issue 29)
            n = math.ceil(self.target_s / per_item * (1.0 - 1e-12))
            if self.per_worker > 0:
                n = min(n, -(-self.left // (self.per_worker * self.workers)))
                n = max(n, math.ceil(MIN_TASK_SECONDS / per_item))
        n = max(1, min(n, self.left))
        self.left -= n
        return n

    def refund(self, n):
        """n of the last ``next()``'s items were not taken (a task of whole runs whose steps
        came to less than the size asked): they are left for the next tasks; n < 0: the task
        took more than asked."""
        self.left += int(n)


def take(it, n):
    """The next (at most) n items of iterator it, as a list."""
    out = []
    for _ in range(n):
        try:
            out.append(next(it))
        except StopIteration:
            break
    return out


def run_seconds(res):
    """s of run time of a sample's result: its share of its batch's CPU time (``cpu_s``), else
    the sum of its rows' wall times. CPU time, so that a loaded machine, where a run's wall
    time is several times its work, does not shrink the tasks to one sample each (the
    scheduler's and the main process's cost per task grows with the load too; issue 29)."""
    cpu = res.get("cpu_s")
    if cpu is not None:
        return max(0.0, float(cpu))
    return sum(r.get("wall_time") or 0.0 for r in res.get("rows", ()))
