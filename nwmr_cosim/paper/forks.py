"""Forked worker processes of `paper` and `run` (issue 29 item 4): the runs
(``forked_runs``: workers fed from a shared counter, their results through unlinked temporary
files) and the output jobs (``parallel``: figures, CSVs and tables shared by this process and
forked ones, each figure kind in one process first). Both hand jobs out through shared
counters whose locks are taken within HANDOUT_LOCK_WAIT, raise the first exception in job
order once every process has stopped, treat a worker that dies as an EnvironmentFailure (never
a wait), and end their workers on any exception (^C included: SIGTERM, at most END_WAIT s,
then SIGKILL). ``freeze_collector`` / ``thaw_collector`` keep what outlives the jobs out of the
cyclic collector's passes, here and in the forked processes.

What the jobs are, and where they go, is ``paper.study``'s.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing as mp
import os
import pickle
import signal
import tempfile
import threading
from multiprocessing.connection import wait

from ..core.errors import EnvironmentFailure
from ..core.signals import die_with_parent, sigterm_as_interrupt
from ..sim import runner

__all__ = ["forked_runs", "parallel", "freeze_collector", "thaw_collector", "HANDOUT_LOCK_WAIT",
           "END_WAIT"]


# s: a hand-out lock (a semaphore shared by forked processes) held this long was left held by
# a process that died holding it (a SIGKILL between acquire and release): an error, not a wait
HANDOUT_LOCK_WAIT = 30.0


@contextlib.contextmanager
def _handout_lock(shared):
    """The lock of a shared counter (multiprocessing Value or Array), taken within
    HANDOUT_LOCK_WAIT s, else EnvironmentFailure."""
    lock = shared.get_lock()
    if not lock.acquire(timeout=HANDOUT_LOCK_WAIT):
        raise EnvironmentFailure("a worker process died while handing out jobs (their lock "
                                 "is still held); the files already written are whole; run again")
    try:
        yield
    finally:
        lock.release()


class _Ends:
    """Jobs 0..n-1 handed out once each across forked processes: the run workers take them
    from the front, this process (after its `meanwhile` work) from the back."""

    def __init__(self, ctx, n):
        self.ends = ctx.Array("i", [0, n])       # [next from the front, one past the back]

    def take(self, back=False):
        """The next job's index, or None when none is left."""
        with _handout_lock(self.ends):
            i, j = self.ends[0], self.ends[1]
            if i >= j:
                return None
            if back:
                self.ends[1] = j - 1
                return j - 1
            self.ends[0] = i + 1
            return i

    def stop(self):
        """No job is handed out any more (best effort: a lock left held by a dead process is
        an error in whoever takes next)."""
        try:
            with _handout_lock(self.ends):
                self.ends[0] = self.ends[1]
        except EnvironmentFailure:
            pass


def _write_all(fd, data):
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _run_child(jobs, ends, key, conn, out, parent, run, prepare, ahead=None):
    """A forked run worker: its own Master, then jobs from the front of `ends` until none is
    left. Each result is pickled into this worker's unlinked temporary file `out` (an fd) and
    only (index, True, (offset, size)) goes down `conn`: a 20 s run's result is about 0.7 MB,
    and sent through the pipe it stalled this worker at every 64 kB until the parent's reader
    thread, waiting for the GIL behind the matplotlib import, took it. A job that raises
    stops the hand-out and sends (index, False, exception); then the end mark (None). With
    `ahead` = (native scenarios, described scenarios, FMI version), the native FMUs are
    prepared first and ("prepared", True, {controller: FMU path} of the described ones) sent."""
    die_with_parent(parent)           # never outlives a killed command (issue 28 item 1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)       # the parent handles ^C and ends us
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    offset, i = 0, None
    try:
        if ahead is not None:
            # a build may run here (CasADi, gcc): when the parent ends this worker (its ^C or
            # SIGTERM), fmu_build's clean-up must run (it kills the compilers' process groups
            # and removes its temporary files), as it did when this ran in the parent
            try:
                with sigterm_as_interrupt():
                    fmus = prepare(*ahead)
            except KeyboardInterrupt:
                os._exit(1)           # cleaned up; the parent is ending the command
            conn.send(("prepared", True, fmus))
        with runner.MASTER_LOCK:
            master = runner.master_for(*key)
            while (i := ends.take()) is not None:
                data = pickle.dumps(run(master, jobs[i]), protocol=pickle.HIGHEST_PROTOCOL)
                try:
                    _write_all(out, data)
                except OSError as exc:     # not the output folder's: the temp dir's
                    raise EnvironmentFailure(
                        f"a run's result cannot be passed on through the temporary directory "
                        f"'{tempfile.gettempdir()}' ({exc.strerror or exc}); nothing was "
                        "written; free space there and run again") from None
                conn.send((i, True, (offset, len(data))))
                offset += len(data)
    except Exception as exc:  # noqa: BLE001 - handed to the parent, raised there
        ends.stop()
        conn.send((i, False, _sendable(exc)))
    conn.send(None)
    conn.close()


def _sendable(exc):
    """exc, if it comes back whole from pickle (the parent unpickles it); else a RuntimeError
    with its type and words. Some exceptions pickle but do not unpickle (fmpy's
    FMICallException takes two arguments to __init__): the parent's recv() then raised a
    TypeError about __init__, which replaced the real error."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001 - whatever stops the round trip
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _collect(children, ends, got, errors, report, n, prepared):
    """The parent's reader of the run workers (a thread): their results, unpickled from their
    files as each one ends ({index: RunResult} into `got`, then ``report(index, result)``),
    their exceptions into `errors` ({index: exception}); a worker gone without its end mark
    stops the hand-out and is an EnvironmentFailure (key `n`, after every job's); a worker's
    prepared native FMUs go into `prepared` ("fmus")."""
    live = {conn: (proc, out) for proc, conn, out in children}
    try:
        while live:
            ready = set(wait([*live, *(proc.sentinel for proc, _ in live.values())]))
            for conn, (proc, out) in list(live.items()):
                if conn not in ready and proc.sentinel not in ready:
                    continue
                try:
                    msg = conn.recv() if conn.poll() else EOFError
                except EOFError:
                    msg = EOFError
                if msg is EOFError:       # gone without its end mark: killed, or crashed
                    del live[conn]
                    ends.stop()
                    proc.join(5)
                    errors.setdefault(n, EnvironmentFailure(
                        f"a run worker (pid {proc.pid}) ended with exit code {proc.exitcode} "
                        "before its runs were done; run again"))
                elif msg is None:
                    del live[conn]
                else:
                    i, ok, value = msg
                    if i == "prepared":
                        prepared["fmus"] = value
                        continue
                    if not ok:
                        errors[-1 if i is None else i] = value     # None: before any job
                        continue
                    off, size = value
                    got[i] = res = pickle.loads(os.pread(out, size, off))
                    report(i, res)
    except BaseException as exc:  # noqa: BLE001 - raised by the main thread
        ends.stop()
        errors.setdefault(-2, exc)


# s a forked worker ended by SIGTERM has for its clean-up (a native build's: its compilers'
# process groups killed, its temporary files removed) before it is killed
END_WAIT = 5.0


def _end(proc):
    """End a forked worker: SIGTERM, at most END_WAIT s for it to go, then SIGKILL."""
    proc.terminate()
    proc.join(END_WAIT)
    if proc.is_alive():
        proc.kill()
        proc.join(END_WAIT)


def forked_runs(jobs, workers, key, run, meanwhile, report, prepared, ahead=None,
                prepare=None):
    """The runs `jobs` on `workers` forked run workers (``_run_child``), which take the jobs
    from the front while this process does `meanwhile` (if any) and then takes the jobs not
    yet started from the back, on its own Master (``paper.run_scenarios``).

    Parameters
    ----------
    jobs : list
        (scenario, controller, ...) tuples, in the order they are handed out.
    workers : int
        Forked run workers.
    key : tuple
        (fmu, fmi_version, names) of ``runner.master_for``: each process's plant.
    run : callable
        run(master, job) -> a picklable result (a RunResult).
    meanwhile : callable or None
        This process's own work, called with a function that says whether runs go on.
    report : callable
        report(scenario name, controller, result), as each run ends (in a reader thread).
    prepared : dict
        Gets {"fmus": ...} from a worker that prepared native FMUs (`ahead`).
    ahead : tuple or None
        prepare(*ahead) is called by the (one) worker before its runs (a native build may
        run there); this process, which has not prepared, then takes no run back.
    prepare : callable or None
        See `ahead`.

    Returns
    -------
    list
        The results in job order. The first exception (in the order of `jobs`) is raised once
        every worker has stopped; a worker that dies is an EnvironmentFailure, never a wait;
        on any exception (^C included) the workers are ended. Workers that sent their end
        mark are not waited for (they only free their FMU)."""
    ctx = mp.get_context("fork")
    ends = _Ends(ctx, len(jobs))
    got, errors, here, children = {}, {}, {}, []

    def done(k, res):
        report(jobs[k][0].name, jobs[k][1], res)
    reader = None
    try:
        for _ in range(workers):
            out = tempfile.TemporaryFile()        # unlinked: nothing is left behind
            children.append([None, None, out])
            r, w = ctx.Pipe(duplex=False)
            children[-1][1] = r
            proc = ctx.Process(target=_run_child, args=(jobs, ends, key, w, out.fileno(),
                                                        os.getpid(), run, prepare, ahead),
                               daemon=True)
            try:
                proc.start()
            finally:                              # the child's end: the child has its copy
                w.close()
            children[-1][0] = proc
        reader = threading.Thread(target=_collect, name="nwmr-run-results",
                                  args=([(p, r, o.fileno()) for p, r, o in children], ends,
                                        got, errors, done, len(jobs), prepared), daemon=True)
        reader.start()
        if meanwhile is not None:
            meanwhile(reader.is_alive)             # the runs go on while a worker does
        if meanwhile is not None and ahead is None:
            with runner.MASTER_LOCK:
                master = runner.master_for(*key)
                while not errors and (k := ends.take(back=True)) is not None:
                    try:
                        here[k] = run(master, jobs[k])
                    except Exception as exc:  # noqa: BLE001 - raised below, in job order
                        ends.stop()
                        errors[k] = exc
                        break
                    done(k, here[k])
        reader.join()
    except BaseException:
        errors.setdefault(-3, None)               # the workers are ended below
        raise
    finally:
        ends.stop()
        for proc, r, out in children:
            if errors and proc is not None and proc.is_alive():
                _end(proc)
        if reader is not None:
            reader.join()
        for proc, r, out in children:
            if r is not None:
                r.close()
            out.close()
    if errors:
        raise errors[min(errors)]
    return [here[k] if k in here else got[k] for k in range(len(jobs))]


def _take(counter, n, leave=0):
    """The next index of a group of n jobs from its shared counter, or None when all but
    `leave` are taken."""
    with _handout_lock(counter):
        i = counter.value
        if i >= n - leave:
            return None
        counter.value = i + 1
    return i


class _Dispenser:
    """Jobs handed out once each across forked processes: process p first takes the jobs of
    its own group (the figure kinds given to it), then the others' groups, then the common
    ones (the CSVs): the short jobs come last, so the processes end within one short job of
    each other instead of one figure. Of another process's group it never takes the last
    job: that process draws it next, as a later figure of its kind, while here it would be a
    first one (its figure built and its ticks made again: about twice the cost), which ended
    `paper` up to a figure later than leaving it."""

    def __init__(self, ctx, groups):
        self.groups = groups                          # per process, then the common group
        self.counters = [ctx.Value("i", 0) for _ in groups]

    def take(self, p):
        last = len(self.groups) - 1
        for g in (p, *range(last), last):
            i = _take(self.counters[g], len(self.groups[g]), leave=int(g not in (p, last)))
            if i is not None:
                return self.groups[g][i]
        return None

    def stop(self):
        for c, g in zip(self.counters, self.groups):
            try:
                with _handout_lock(c):
                    c.value = len(g)
            except EnvironmentFailure:   # a lock left held by a dead process: as _Ends.stop
                pass


def _groups(kinds, nproc):
    """Job indices per process and common: each kind (a figure kind; None: no kind) goes
    whole to one process, the one with the fewest jobs so far (most numerous kinds first), so
    a kind's first, dearer draw is paid once; kind-less jobs are common."""
    by_kind = {}
    for i, k in enumerate(kinds):
        by_kind.setdefault(k, []).append(i)
    common = by_kind.pop(None, [])
    groups = [[] for _ in range(nproc)]
    for k in sorted(by_kind, key=lambda k: (-len(by_kind[k]), by_kind[k][0])):
        min(groups, key=len).extend(by_kind[k])
    for g in groups:
        g.sort()
    return groups + [common]


def freeze_collector():
    """gc.freeze(); True when the matching ``thaw_collector`` is to unfreeze, that is when nothing was
    frozen before: what a library caller froze itself (before its own forks), or the command
    at its start (cli), stays frozen."""
    mine = gc.get_freeze_count() == 0
    gc.freeze()
    return mine


def thaw_collector(mine):
    if mine:
        gc.unfreeze()


def _job_child(jobs, dispenser, p, conn, parent, finish=None):
    """A forked job process: take jobs until none is left, send (i, ok, path or exception),
    call `finish` (if any), send its end mark."""
    die_with_parent(parent)           # never outlives a killed command (issue 28 item 1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)       # the parent handles ^C and ends us
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    while (i := dispenser.take(p)) is not None:
        try:
            conn.send((i, True, _shown(jobs[i]())))
        except Exception as exc:  # noqa: BLE001 - handed to the parent, raised there
            dispenser.stop()
            conn.send((i, False, _sendable(exc)))
    if finish is not None:
        finish()
    conn.send(None)
    conn.close()


def _shown(value):
    return value if isinstance(value, bytes) else str(value)


def parallel(jobs, workers, kinds=None, finish=None):
    """Run zero-argument callables on `workers` processes: this one and `workers - 1` forked
    ones. Jobs of one kind (`kinds[i]`, e.g. the figure kind; None: any process) go to one
    process first (its first figure of a kind costs about 1.4 times a later one), the others
    are taken in turn from shared counters; a process out of work takes another's. This
    process, where matplotlib is imported and the figures are built, draws as well instead of
    waiting. Each process calls `finish` (zero arguments, e.g. saving what its jobs cached)
    once its jobs are done. Returns str(result) in job order (bytes stay bytes: a job's
    pickled values); the first exception (in job order) is raised once every process has
    stopped, and a forked process that dies is an error, never a wait."""
    if workers <= 1 or len(jobs) < 2 or "fork" not in mp.get_all_start_methods():
        done = [_shown(j()) for j in jobs]
        if finish is not None:
            finish()
        return done
    ctx = mp.get_context("fork")
    n = len(jobs)
    nproc = min(workers, n)
    dispenser = _Dispenser(ctx, _groups(kinds or [None] * n, nproc))
    done, errors, children = {}, {}, []
    # what exists now (matplotlib, the runs, the figures) outlives the jobs: kept out of the
    # cyclic collector's full passes here and in the forked process (a full pass over it
    # costs ~0.07 s and, after a fork, copies every page it touches)
    mine = freeze_collector()
    try:
        for p in range(1, nproc):
            r, w = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_job_child,
                               args=(jobs, dispenser, p, w, os.getpid(), finish), daemon=True)
            try:
                proc.start()
            except BaseException:                 # no child: neither end is anyone's
                r.close()
                raise
            finally:
                w.close()
            children.append((proc, r))
        while (i := dispenser.take(0)) is not None:
            try:
                done[i] = _shown(jobs[i]())
            except Exception as exc:  # noqa: BLE001 - raised below, in job order
                dispenser.stop()
                errors[i] = exc
        if finish is not None:
            finish()
        for proc, conn in children:
            while True:
                wait([conn, proc.sentinel])
                try:
                    msg = conn.recv() if conn.poll() else None
                except EOFError:          # gone without its end mark: killed, or crashed
                    proc.join(5)
                    raise EnvironmentFailure(
                        f"an output worker (pid {proc.pid}) ended with exit code "
                        f"{proc.exitcode} before its jobs were done; the files already "
                        "written are whole; run again") from None
                if msg is None:
                    break
                i, ok, value = msg
                (done if ok else errors)[i] = value
    finally:
        for proc, conn in children:
            if proc.is_alive():
                _end(proc)
            proc.join(END_WAIT)
            conn.close()
        thaw_collector(mine)
    if errors:
        raise errors[min(errors)]
    missing = [i for i in range(n) if i not in done]
    if missing:
        raise EnvironmentFailure(f"output jobs {missing} were not done; run again")
    return [done[i] for i in range(n)]
