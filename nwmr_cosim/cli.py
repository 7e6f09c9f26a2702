"""The `nwmr-cosim` command line (contract: shared design.md, "CLI contract").

This module parses arguments and calls the library: each subcommand is one handler below
that passes plain arguments to one public function (the same ones `import nwmr_cosim as nc`
offers) and prints what it returned. A `UserError` becomes a one-line message and exit code 2,
never a traceback.
"""

import gc
import os
import sys

# The command (`nwmr-cosim ...`, `python -m nwmr_cosim.cli`), not a library import, and not
# a spawned child of the command: multiprocessing's spawn runs the console script again as
# __mp_main__ with the command's argv (a dask worker of sweep and claims), and that child never
# calls _lib, so it kept the cyclic collector off and the command's SIGINT handler for its life
_EARLY = ((__name__ == "__main__" or os.path.basename(sys.argv[0] or "") == "nwmr-cosim")
          and "__mp_main__" not in sys.modules)
if _EARLY:
    # the modules the command loads (numpy, fmpy, the project's) live as long as the process:
    # the cyclic collector's 60-odd passes over them while they load were about 13 ms of every
    # command's serial start (gc.callbacks, 2026-12-22); _lib resumes it once the command's
    # module is loaded, with what exists then frozen (kept out of later passes)
    gc.disable()

import signal  # noqa: E402


def _interrupted_early(signum, frame):
    os.write(2, b"nwmr-cosim: interrupted\n")
    os._exit(130)


_SIGINT_SEEN = []


def _interrupt(signum, frame):
    """Python's own Ctrl-C, remembered: a KeyboardInterrupt inside a C extension's import
    surfaces as an ImportError (numpy's "PyCapsule_Import could not import ..."), which is then
    reported as the interruption it was."""
    _SIGINT_SEEN.append(signum)
    raise KeyboardInterrupt


# The command: a Ctrl-C while the modules below load ends it with main's one line, not an
# import's traceback.
if _EARLY:
    signal.signal(signal.SIGINT, _interrupted_early)

import argparse  # noqa: E402 - after the handler
import importlib  # noqa: E402
import traceback  # noqa: E402

from .core.errors import EnvironmentFailure, FMUError, UserError, cli_spelling, one_line
from .core.signals import run_stoppable, sweep_aside


# Each handler imports its command's modules when it runs: `nwmr-cosim --help` and each command
# load only what that command needs, and a missing dependency of one command (say python-control
# for analyze) breaks that command alone, with one line (main's ImportError branch).
def _lib(name):
    """The command's module. A Ctrl-C while it loads (numpy, python-control, CasADi, dask: C
    extensions) waits until the import is over and is then the KeyboardInterrupt it would have
    been: one raised inside an import has crashed the process (numpy's C import, SIGSEGV) or
    printed a traceback from importlib's lock callback ("Exception ignored in ...")."""
    module = sys.modules.get(name)
    if module is None:
        module = _import(name)
    if _EARLY and not gc.isenabled():    # the command's modules are loaded (see gc.disable above)
        gc.freeze()
        gc.enable()
    return module


def _import(name):
    if not (_EARLY and signal.getsignal(signal.SIGINT) is _interrupt):
        return importlib.import_module(name)
    seen = []
    signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    try:
        module = importlib.import_module(name)
    finally:
        signal.signal(signal.SIGINT, _interrupt)
    if seen:
        _interrupt(seen[0], None)
    return module


# The commands that build C (CasADi's code generation and gcc) run in a child process that
# Ctrl-C and SIGTERM always stop (core.signals.run_stoppable: CasADi can swallow a signal).
def _build_fmu(a):
    for path in run_stoppable(_lib("nwmr_cosim.fmi.plant").build_fmus, a.output, a.platforms):
        print(path)
    return 0


def _paper(a):
    return _lib("nwmr_cosim.paper.study").write_paper(
        a.output, duration=a.duration, fmi_version=a.fmi_version, fmu=a.fmu, workers=a.workers,
        settling_band=a.settling_band, plots=not a.no_plots, backend=a.backend)


def _run(a):
    return _lib("nwmr_cosim.paper.study").write_run(
        a.scenario, a.output, duration=a.duration, fmi_version=a.fmi_version, fmu=a.fmu,
        workers=a.workers, settling_band=a.settling_band, plots=not a.no_plots, backend=a.backend)


def _print_valid(path):
    problems = _lib("nwmr_cosim.export.fmus").validate(path)
    if problems:
        raise UserError(f"exported FMU '{path}' fails validation: {'; '.join(problems)}")
    print(path)
    return 0


def _export_controller(a):
    return _print_valid(run_stoppable(_lib("nwmr_cosim.export.fmus").export_controller,
                                      a.name, a.output, backend=a.backend,
                                      fmi_version=a.fmi_version, platforms=a.platforms))


def _export_reference(a):
    return _print_valid(run_stoppable(_lib("nwmr_cosim.export.fmus").export_reference,
                                      a.name, a.output, backend=a.backend,
                                      fmi_version=a.fmi_version, platforms=a.platforms))


def _export_ssp(a):
    print(run_stoppable(_lib("nwmr_cosim.export.ssp").export_ssp, a.scenario, a.output,
                        a.controller, backend=a.backend, fmi_version=a.fmi_version,
                        platforms=a.platforms))
    return 0


def _export_container(a):
    print(run_stoppable(_lib("nwmr_cosim.export.container").export_container, a.scenario,
                        a.output, a.controller, fmi_version=a.fmi_version, backend=a.backend,
                        container=a.container, coupling=a.coupling, platforms=a.platforms))
    return 0


def _cross_check(a):
    print(run_stoppable(_lib("nwmr_cosim.sim.cross_check").cross_check, a.output, a.experiment,
                        a.controller, fmi_versions=a.fmi_version or (2, 3), platforms=a.platforms,
                        **({} if a.duration is None else {"duration": a.duration})))
    return 0


def _analyze(a):
    for path in _lib("nwmr_cosim.analysis.pipeline").write_analysis(a.output):
        print(path)
    return 0


def _tls(a):
    return {k: getattr(a, f"tls_{k}", None) for k in ("ca_file", "cert", "key")}


def _sweep(a):
    if a.scheduler and a.workers:
        print("sweep: --workers is ignored with --scheduler (the cluster's workers are used)",
              file=sys.stderr)
    outcome = _lib("nwmr_cosim.montecarlo.sweep").sweep(
        a.config, a.output, samples=a.samples, workers=a.workers, scheduler=a.scheduler,
        resume=a.resume, connect_timeout=a.connect_timeout, backend=a.backend, tls=_tls(a))
    s, cfg = outcome.summary, outcome.config
    print(f"{'controller':<10s} {'runs':>5s} {'failed':>6s} {'y_e_rms median/p95/worst [cm]':>32s}")
    for c in cfg.controllers:
        b = s["per_controller"][c]
        st = b["metrics"]["y_e_rms"]
        cells = "/".join("-" if st[k] is None else f"{100 * st[k]:.3f}" for k in ("median", "p95", "worst"))
        print(f"{c:<10s} {b['runs']:>5d} {b['failed']:>6d} {cells:>32s}")
    print(f"{outcome.runs_this_call} runs in {outcome.elapsed_s:.1f} s; "
          f"{len(outcome.files)} files in {outcome.outdir}")
    if outcome.lost_samples:
        print(f"sweep: {len(outcome.lost_samples)} samples lost to worker errors (first: "
              f"{outcome.lost_samples[0][1]}); run again with --resume to retry them", file=sys.stderr)
        return 1
    return 0


def _claims(a):
    outcome = _lib("nwmr_cosim.claims.map").claims_map(
        a.output, periods=a.periods, varrho=a.varrho, sensing=a.sensing, workers=a.workers,
        scheduler=a.scheduler, resume=a.resume, connect_timeout=a.connect_timeout, tls=_tls(a),
        backend=a.backend, bands=a.bands)
    print(_lib("nwmr_cosim.claims.writer").terminal_summary(outcome.points))
    print(f"{outcome.info['runs']} runs in {outcome.info['elapsed_s']:.1f} s on "
          f"{outcome.info['executor']}; {len(outcome.files)} files in {outcome.outdir}")
    if outcome.lost:
        print(f"claims: {len(outcome.lost)} runs lost (first: {outcome.lost[0][1]}); run again "
              "with --resume to do them", file=sys.stderr)
        return 1
    return 0


_COMMANDS = {"build-fmu": _build_fmu, "paper": _paper, "run": _run,
             "export-controller": _export_controller, "export-reference": _export_reference,
             "export-ssp": _export_ssp, "export-container": _export_container,
             "cross-check": _cross_check,
             "analyze": _analyze, "sweep": _sweep, "claims": _claims}


def _add_common_run_args(s):
    """Options shared by `paper` and `run`."""
    s.add_argument("--fmu", default=None,
                   help="plant FMU to use instead of the bundled one (needs the contract variables)")
    s.add_argument("--workers", type=int, default=1,
                   help="worker processes for the runs (default: 1; each loads the FMU once; with "
                        "figures this process also runs what is left after preparing them)")
    s.add_argument("--settling-band", type=float, nargs=3, metavar=("X", "Y", "PHI"), default=None,
                   help="absolute settling bands for x_e (m), y_e (m), phi_e (rad) "
                        "(default: 0.005 0.005 0.01)")
    s.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    _add_backend_arg(s)


def _add_backend_arg(s):
    s.add_argument("--backend", choices=("python", "native"), default="python",
                   help="python: the Python controllers (default); native: their native FMUs "
                        "generated with CasADi (built once into the cache)")


def _add_export_args(s, default_version, what=""):
    """--backend and --fmi-version of the export commands."""
    s.add_argument("--backend", choices=("native", "pythonfmu"), default="native",
                   help="native: C, no Python at the importer, Linux, Windows and aarch64 "
                        "binaries (default); pythonfmu: Python inside, FMI 2 only, Linux only "
                        "(x86_64-linux), needs Python and numpy in the importer")
    s.add_argument("--fmi-version", type=int, choices=(2, 3), default=default_version,
                   help=f"FMI version {what} (default: {default_version})".replace("  ", " "))
    _add_platforms_arg(s)


def _add_platforms_arg(s):
    """--platforms of the commands that build native binaries (docs/export.md, "Platforms")."""
    s.add_argument("--platforms", default=None, metavar="LIST",
                   help="comma-separated binaries to put in the FMU: x86_64-linux, x86_64-windows, "
                        "aarch64-linux, or host (default: every platform whose compiler is "
                        "installed; each one left out is named on stderr)")


def _add_tls_args(s):
    """Mutual TLS for --scheduler tls://HOST:PORT (docs/sweep.md, "Security")."""
    s.add_argument("--tls-ca-file", default=None, metavar="PEM",
                   help="with --scheduler tls://: the cluster's CA certificate (default: dask's "
                        "distributed.comm.tls.ca-file)")
    s.add_argument("--tls-cert", default=None, metavar="PEM",
                   help="with --scheduler tls://: this client's certificate (default: dask's "
                        "distributed.comm.tls.client.cert)")
    s.add_argument("--tls-key", default=None, metavar="PEM",
                   help="with --scheduler tls://: this client's private key (default: dask's "
                        "distributed.comm.tls.client.key, or the key inside --tls-cert)")


class _Parser(argparse.ArgumentParser):
    """A bad option is one line and exit 2 like every other bad input (argparse's default
    prints the usage block first)."""

    def error(self, message):
        # an argument may hold any character: shown escaped, the message stays one line
        self.exit(2, f"nwmr-cosim: error: {one_line(message)} (see '{self.prog} --help')\n")


def build_parser():
    from .scenario.scenario import duration_arg  # numpy: not before main's Ctrl-C handling
    p = _Parser(
        prog="nwmr-cosim",
        description="FMI co-simulation of the AFNTSMDC wheeled-robot paper.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("build-fmu", help="build NWMRPlant-fmi2.fmu and NWMRPlant-fmi3.fmu")
    s.add_argument("-o", "--output", default="fmus", help="output directory (default: fmus)")
    _add_platforms_arg(s)

    s = sub.add_parser("paper", help="reproduce Sect. 4: 3 experiments x 4 controllers")
    s.add_argument("-o", "--output", default="out/paper", help="output directory (default: out/paper)")
    s.add_argument("--duration", type=duration_arg, default=None,
                   help="override the run length in s (default: the paper's 20 s)")
    s.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="which plant FMU to co-simulate (default: 2)")
    _add_common_run_args(s)

    s = sub.add_parser("run", help="run one user-defined scenario")
    s.add_argument("scenario", help="scenario TOML file, or a built-in name (offset, load, disturbance)")
    s.add_argument("-o", "--output", default="out/run", help="output directory (default: out/run)")
    s.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="which bundled plant FMU to co-simulate (default: 2)")
    s.add_argument("--duration", type=duration_arg, default=None,
                   help="override the scenario's run length in s")
    _add_common_run_args(s)

    s = sub.add_parser("export-controller", help="export a controller as a co-simulation FMU")
    s.add_argument("name", help="CKC, RSMKC, CSMDC, AFNTSMDC or FILE.py:CLASS (native only)")
    s.add_argument("-o", "--output", default=None, help="FMU file (default: NAME.fmu)")
    _add_export_args(s, 2)

    s = sub.add_parser("export-reference", help="export a reference trajectory as an FMU")
    s.add_argument("name", help="circle, line, figure_eight (spline: --backend pythonfmu)")
    s.add_argument("-o", "--output", default=None, help="FMU file (default: Reference_NAME.fmu)")
    _add_export_args(s, 2)

    s = sub.add_parser("export-ssp", help="export the closed loop as an SSP")
    s.add_argument("scenario", nargs="?", default="offset", help="scenario (default: offset)")
    s.add_argument("-o", "--output", default=None, help="SSP file (default: SCENARIO.ssp)")
    s.add_argument("--controller", default="AFNTSMDC", help="controller in the loop (default: AFNTSMDC)")
    _add_export_args(s, 2, what="of the FMUs inside (3: not runnable in fmpy's SSP master)")

    s = sub.add_parser("export-container", help="export the closed loop as one FMU")
    s.add_argument("scenario", nargs="?", default="offset", help="scenario (default: offset)")
    s.add_argument("-o", "--output", default=None, help="FMU file (default: SCENARIO.fmu)")
    s.add_argument("--controller", default="AFNTSMDC", help="controller in the loop (default: AFNTSMDC)")
    s.add_argument("--container", choices=("native", "fmpy"), default="native",
                   help="native: one C binary of plant, controller, reference, disturbance and "
                        "sensor stage, Gauss-Seidel like `run` (default); fmpy: fmpy's container "
                        "FMU of separate FMUs, Jacobi (needed for --backend pythonfmu; its defects: "
                        "docs/export.md)")
    s.add_argument("--coupling", choices=("gauss-seidel", "jacobi"), default=None,
                   help="--container native: gauss-seidel (default, equals `run`) or jacobi (one "
                        "step of delay, equals the SSP masters)")
    _add_export_args(s, 3, what="of the FMU (and of the FMUs inside an fmpy container)")

    s = sub.add_parser("cross-check", help="the native FMUs in the FMI cross-check repository's layout")
    s.add_argument("-o", "--output", required=True, help="repository folder to create (fmus/... inside)")
    s.add_argument("--experiment", default="offset",
                   help="the run the references come from: offset, load, disturbance or a TOML file "
                        "(default: offset)")
    s.add_argument("--controller", default="AFNTSMDC", help="controller (default: AFNTSMDC)")
    s.add_argument("--duration", type=duration_arg, default=None,
                   help="run length in s (default: 9.99, 1000 samples; at most the experiment's; "
                        "fmpy steps a run of more than 1000 samples at twice the period)")
    s.add_argument("--fmi-version", type=int, choices=(2, 3), action="append", default=None,
                   help="FMI version (repeatable; default: 2 and 3)")
    _add_platforms_arg(s)

    s = sub.add_parser("analyze", help="linearised PI inner-loop analysis with python-control")
    s.add_argument("-o", "--output", default="out/analysis", help="output directory (default: out/analysis)")

    s = sub.add_parser("sweep", help="Monte Carlo robustness study on dask")
    s.add_argument("config", help="sweep TOML file (see examples/sweep.toml)")
    s.add_argument("-o", "--output", default="out/sweep", help="output directory (default: out/sweep)")
    s.add_argument("--samples", type=int, default=None, help="override the number of samples N")
    s.add_argument("--workers", type=int, default=None, help="local worker processes (default: cores)")
    s.add_argument("--scheduler", default=None, help="address of an existing dask scheduler")
    s.add_argument("--resume", action="store_true", help="skip samples already in results.csv")
    s.add_argument("--connect-timeout", type=float, default=None, metavar="S",
                   help="seconds to connect to --scheduler and for its first worker (default: 15)")
    s.add_argument("--backend", choices=("python", "native"), default=None,
                   help="native controllers (default where a C compiler is; the same results, "
                        "faster) or python; overrides the config's backend; --resume keeps the sweep's")
    _add_tls_args(s)

    s = sub.add_parser("claims", help="where the paper's claims hold over period x boundary layer x sensing")
    s.add_argument("-o", "--output", default="out/claims", help="output directory (default: out/claims)")
    s.add_argument("--periods", type=float, nargs="+", metavar="S", default=None,
                   help="controller periods in s (default: 0.01 0.005 0.002 0.001)")
    s.add_argument("--varrho", type=float, nargs="+", metavar="X", default=None,
                   help="boundary layers of CSMDC and AFNTSMDC (default: 0.04 0.1 0.2 0.4)")
    s.add_argument("--sensing", nargs="+", choices=("exact", "encoder"), default=None,
                   help="exact state and/or encoder odometry, 2048 counts/rev (default: both)")
    s.add_argument("--bands", type=float, nargs="+", metavar="F", default=None,
                   help="factors of the settling bands, a dimension of the map (default: 0.5 1 2)")
    s.add_argument("--workers", type=int, default=None, help="local worker processes (default: cores; 0: this process)")
    s.add_argument("--scheduler", default=None, help="address of an existing dask scheduler")
    s.add_argument("--resume", action="store_true", help="run only what runs.jsonl does not hold")
    s.add_argument("--connect-timeout", type=float, default=None, metavar="S",
                   help="seconds to connect to --scheduler and for its first worker (default: 15)")
    _add_tls_args(s)
    s.add_argument("--backend", choices=("python", "native"), default=None,
                   help="native: each run in one C call through the closed-loop FMU (default "
                        "where a C compiler is; the same results) or the python controllers; "
                        "--resume keeps the map's")
    return p


def _usable_streams():
    """A closed stdout or stderr (`2>&-`) is None in Python: give it /dev/null, so a progress
    bar or a message does not end the command with an AttributeError."""
    for name in ("stdout", "stderr"):
        if getattr(sys, name) is None:
            setattr(sys, name, open(os.devnull, "w"))


def _stdout_gone(stream):
    """Point stdout's descriptor at /dev/null and drop what its buffer holds: the
    interpreter's own flush at exit must not fail a second time, with a traceback."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass


class _StdoutFailure(Exception):
    """A write to standard output failed (a closed pipe, a full device)."""


class _GuardedStdout:
    """sys.stdout while a command runs: a failed write or flush becomes _StdoutFailure, so
    main can tell a closed `| head` or `> /dev/full` from a file the command could not write."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text):
        try:
            return self.stream.write(text)
        except OSError as exc:
            raise _StdoutFailure(exc.strerror or str(exc)) from None

    def flush(self):
        try:
            self.stream.flush()
        except OSError as exc:
            raise _StdoutFailure(exc.strerror or str(exc)) from None

    def __getattr__(self, name):
        return getattr(self.stream, name)


def _interrupted(exc=None):
    """Exit 130 with one line. When the Ctrl-C broke an import (a C extension half loaded:
    numpy's can crash the interpreter's own exit, "Fatal Python error ... finalizing"), the
    command ends here at once: nothing of it has run, there is nothing to clean up."""
    print("nwmr-cosim: interrupted", file=sys.stderr)
    broke_import = exc is None or any("importlib" in f.filename
                                      for f in traceback.extract_tb(exc.__traceback__))
    if _EARLY and broke_import:
        sys.stderr.flush()
        os._exit(130)
    return 130


def _not_available(exc, command):
    """A missing dependency of one subcommand must not look like a crash of the tool (exit 2,
    its first line); an import a Ctrl-C broke is the interruption (exit 130)."""
    if _SIGINT_SEEN:
        return _interrupted()
    first = (str(exc).strip().splitlines() or [""])[0]
    print(f"nwmr-cosim: error: '{command}' is not available: {first}", file=sys.stderr)
    return 2


def main(argv=None):
    """Run the command line `argv` (None: sys.argv[1:]); returns its exit code. As the command
    itself (``nwmr-cosim``, ``python -m nwmr_cosim.cli``) it ends the process here (``_leave``)."""
    if _EARLY:
        sweep_aside()        # the stale temp-folder sweep may go on in a child (core.signals)
    rc = _main(argv)
    if _EARLY:
        _leave(rc)
    return rc


def _leave(rc):
    """End the command's process with exit code `rc` once the streams are flushed and the exit
    handlers have run (the plant's release, multiprocessing's finalisers: ``atexit``), without
    the interpreter's teardown: freeing every module and object one by one (matplotlib, the
    figures, the runs) cost `paper` 20 to 40 ms of wall time at its end that the OS does at once
    (bench/bench_figures.py --command, 2026-12-22). Returns (the normal exit follows) when `rc`
    is not an exit code, another thread still runs (the interpreter would wait for it) or a
    stream cannot be flushed (the interpreter reports it)."""
    import atexit  # only the command's end uses it
    import threading  # only the command's end uses it
    if not isinstance(rc, int) or threading.active_count() > 1:
        return
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        return
    atexit._run_exitfuncs()          # the atexit module's own call, as the interpreter's exit makes it
    os._exit(rc)


def _main(argv=None):
    _usable_streams()
    try:
        # numpy and the scenario's modules load here, still under _interrupted_early (one line,
        # exit 130, nothing to clean up yet): a KeyboardInterrupt raised inside numpy's C
        # import has crashed the process (SIGSEGV, about 1 in 50 Ctrl-Cs 0.2 s after the start)
        parser = build_parser()
        if _EARLY and signal.getsignal(signal.SIGINT) is _interrupted_early:
            signal.signal(signal.SIGINT, _interrupt)   # from here: KeyboardInterrupt
        args = parser.parse_args(argv)
    except SystemExit as exc:        # a bad option (exit 2, one line) or --help (0): as a code
        return exc.code
    except KeyboardInterrupt as exc:  # Ctrl-C while the parser's modules load
        return _interrupted(exc)
    except ImportError as exc:
        return _not_available(exc, "nwmr-cosim")
    handler = _COMMANDS[args.command]
    real_stdout, sys.stdout = sys.stdout, _GuardedStdout(sys.stdout)
    try:
        with cli_spelling():          # messages name the flags (--samples), not Python's names
            rc = handler(args) or 0
        sys.stdout.flush()           # here, not at exit: a closed pipe or a full device is one line
        return rc
    except ImportError as exc:
        return _not_available(exc, args.command)
    except UserError as exc:
        print(f"nwmr-cosim: error: {exc}", file=sys.stderr)
        return 2
    except FMUError as exc:                # its log may hold line breaks: one line still
        print(f"nwmr-cosim: FMU error: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except EnvironmentFailure as exc:      # the machine failed, not the input: nothing recorded as a result
        print(f"nwmr-cosim: error: {one_line(str(exc))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        return _interrupted(exc)
    except _StdoutFailure as exc:           # `| head` gone, `> /dev/full`: the results are on disk
        _stdout_gone(real_stdout)
        print(f"nwmr-cosim: error: cannot write to standard output: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:                  # a file no layer below named (a full disk): one line
        where = f"'{exc.filename}': " if exc.filename is not None else ""
        print(f"nwmr-cosim: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1
    finally:
        sys.stdout = real_stdout
        if _EARLY:
            # the command is over: a Ctrl-C from here must not cut the exit's clean-up in half
            # (a KeyboardInterrupt inside fmpy's freeLibrary, in the atexit release of the
            # plant, left the process to crash with SIGSEGV: seen by test_kill_run_anywhere)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            # the command ends here and the OS takes its memory back: the interpreter's exit
            # (its last collection and the freeing of what is left: matplotlib, the figures,
            # the runs) cost a process holding the paper's figures about 0.35 s of CPU, and
            # nothing once frozen (measured with and without, 2026-12-22, at a load of 10)
            gc.freeze()


if __name__ == "__main__":
    sys.exit(main())
