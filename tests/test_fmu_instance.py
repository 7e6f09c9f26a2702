"""The FMU-instance layer (nwmr_cosim.fmi.instance), issue 10 "What must show":

- every path that runs an FMU (Master FMI 2 / 3, analysis co-simulation, SSP delayed loop,
  FMUController, ME linearisation) reports the FMU's own message for r = -1, in a fresh process
  and again after other FMU instances were created and freed there (the original bug:
  analysis.cosimulate lost the message once a Master existed);
- only fmu_instance instantiates FMUs (an AST scan of the package; the scanner is shown to
  flag each forbidden form);
- extracted FMU directories are shared per process and removed: at close, at interpreter
  exit, at the exit of multiprocessing workers, and (for killed processes) by the next process.
"""

import ast
import shutil
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from nwmr_cosim.fmi import description as fmu_description
from nwmr_cosim.fmi import instance as fmu_instance
from nwmr_cosim.core.errors import FMUError, UserError
from nwmr_cosim.sim.master import Master

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "nwmr_cosim"
PLANT_MSG = "r = -1 m is out of range"           # the plant's own check (nwmr_model.c)
CTRL_MSG = "r = -1.0 is out of range"            # the controller FMU's (its constructor's) check


def _run(code, env=None, timeout=300):
    e = dict(os.environ, PYTHONPATH=str(ROOT))
    e.update(env or {})
    p = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                       text=True, cwd=str(ROOT), env=e, timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    return p.stdout


# --------------------------------------------------------------------------------------------
# (a) the FMU's own message on every path, before and after other instances lived
# --------------------------------------------------------------------------------------------
_PATHS = r'''
import json, sys
from nwmr_cosim.core.errors import FMUError
from nwmr_cosim.controllers import make_controller
from nwmr_cosim.laws.trajectories import make_trajectory

def master(v):
    from nwmr_cosim.sim.master import Master
    with Master(fmi_version=v) as m:
        res = m.run(make_controller("CKC"), make_trajectory("circle"), 0.1, parameters={"r": -1})
    return res.fail_reason or ""

def err(fn):
    try:
        fn()
    except FMUError as exc:
        return str(exc)
    return "no error"

def cosim():
    from nwmr_cosim.analysis import cosimulate
    return err(lambda: cosimulate(make_controller("CKC"), make_trajectory("circle"), 0.1,
                                  parameters={"r": -1}))

def ssp():
    from nwmr_cosim.sim.delayed import delayed_loop
    return err(lambda: delayed_loop(make_controller("CKC"), make_trajectory("circle"), 0.1,
                                    parameters={"r": -1}))

def plant_me():
    from nwmr_cosim.analysis.linearize import PlantME
    return err(lambda: PlantME(parameters={"r": -1}))

def controller():
    from nwmr_cosim.fmi.controller import FMUController
    from nwmr_cosim.sim.master import Master
    with Master() as m, FMUController(sys.argv[2], parameters={"r": -1.0}) as fc:
        res = m.run(fc, make_trajectory("circle"), 0.1)
    return res.fail_reason or ""

def churn():
    """Other FMU instances of every kind, created and freed."""
    from nwmr_cosim.sim.master import Master
    from nwmr_cosim.analysis.linearize import PlantME
    from nwmr_cosim.fmi.controller import FMUController
    for v in (2, 3):
        with Master(fmi_version=v) as m:
            assert m.run(make_controller("CKC"), make_trajectory("circle"), 0.05).ok
    with PlantME() as p:
        p.derivatives({"v": 0.1}, {})
    fc = FMUController(sys.argv[2]); fc.reset(); fc.close()

path = {"master2": lambda: master(2), "master3": lambda: master(3), "cosimulate": cosim,
        "delayed_loop": ssp, "PlantME": plant_me, "FMUController": controller}[sys.argv[1]]
first = path()
churn()
second = path()
print(json.dumps([first, second]))
'''


@pytest.fixture(scope="module")
def ckc_fmu(tmp_path_factory):
    from nwmr_cosim.export.fmus import export_controller
    # the pythonfmu FMU this test was written for (its refusal is logged, the run records it);
    # a native FMU refuses r = -1 at the setter itself, which FMUController.reset raises
    return export_controller("CKC", tmp_path_factory.mktemp("ctrl") / "CKC.fmu", backend="pythonfmu")


def _messages(path, ckc_fmu, tmp_path, root=ROOT):
    script = tmp_path / "paths.py"
    script.write_text(_PATHS)
    e = dict(os.environ, PYTHONPATH=str(root))
    p = subprocess.run([sys.executable, str(script), path, str(ckc_fmu)], capture_output=True,
                       text=True, cwd=str(root), env=e, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize("path", ["master2", "master3", "cosimulate", "delayed_loop", "PlantME",
                                  "FMUController"])
def test_every_path_reports_the_fmus_own_message(path, ckc_fmu, tmp_path):
    first, second = _messages(path, ckc_fmu, tmp_path)
    want = CTRL_MSG if path == "FMUController" else PLANT_MSG
    assert want in first, first
    assert want in second, f"after other instances were created and freed: {second!r}"


def test_fmu_error_carries_the_log_attribute():
    from nwmr_cosim.analysis.linearize import PlantME
    with pytest.raises(FMUError) as ei:
        PlantME(parameters={"r": -1})
    assert PLANT_MSG in ei.value.log


# --------------------------------------------------------------------------------------------
# (b) only fmu_instance instantiates FMUs
# --------------------------------------------------------------------------------------------
_FORBIDDEN = {"FMU2Slave", "FMU2Model", "FMU3Slave", "FMU3Model", "instantiate_fmu",
              "FMU1Slave", "FMU1Model"}


def fmu_uses(source):
    """(line, what) of every import / use of fmpy's FMU classes, fmpy.instantiate_fmu and every
    call of a method named ``instantiate``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            for a in node.names:
                if a.name in _FORBIDDEN:
                    found.append((node.lineno, f"import {a.name}"))
        elif isinstance(node, ast.Name) and node.id in _FORBIDDEN:
            found.append((node.lineno, node.id))
        elif isinstance(node, ast.Attribute) and node.attr in _FORBIDDEN:
            found.append((node.lineno, "." + node.attr))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "instantiate"):
            found.append((node.lineno, ".instantiate("))
        elif isinstance(node, ast.Constant) and node.value in _FORBIDDEN:   # getattr(fmi2, "FMU2Slave")
            found.append((node.lineno, repr(node.value)))
    return found


def test_scanner_flags_every_forbidden_form():
    src = textwrap.dedent("""
        from fmpy.fmi2 import FMU2Slave
        from fmpy import fmi3, instantiate_fmu
        import fmpy.fmi2 as f2
        a = f2.FMU2Model(guid="", unzipDirectory="", modelIdentifier="")
        b = fmi3.FMU3Slave
        c = getattr(fmi3, "FMU3Model")
        a.instantiate(callbacks=None)
        instantiate_fmu("x.fmu", None)
    """)
    what = {w for _, w in fmu_uses(src)}
    assert {"import FMU2Slave", "import instantiate_fmu", ".FMU2Model", ".FMU3Slave",
            "'FMU3Model'", ".instantiate(", "instantiate_fmu"} <= what
    assert fmu_uses("x = fmpy.read_model_description('a.fmu')\nfmu_instance.open_fmu('a')") == []


@pytest.mark.slow
def test_only_fmu_instance_instantiates_fmus():
    offenders = []
    for f in sorted(PACKAGE.rglob("*.py")):
        if f == PACKAGE / "fmi" / "instance.py":
            continue
        for line, what in fmu_uses(f.read_text()):
            offenders.append(f"{f.relative_to(ROOT)}:{line}: {what}")
    assert offenders == [], "FMU instantiation outside nwmr_cosim/fmi/instance.py:\n" + "\n".join(offenders)


# --------------------------------------------------------------------------------------------
# (c) extraction: once per process, removed when no longer needed
# --------------------------------------------------------------------------------------------
def test_extraction_is_shared_and_removed_at_close(tmp_path):
    # a private copy of the FMU: another test's live Master (e.g. the runner's per-process
    # cache) may already share the bundled FMU's extraction
    import shutil
    from nwmr_cosim.fmi.plant import bundled_fmu
    fmu = shutil.copy(bundled_fmu(2), tmp_path / "plant.fmu")
    before = set(fmu_instance.extraction_dirs())
    m1, m2 = Master(fmu), Master(fmu)
    new = set(fmu_instance.extraction_dirs()) - before
    assert len(new) == 1 and m1.instance.unzip_dir == m2.instance.unzip_dir   # extracted once
    d = new.pop()
    m1.close()
    assert os.path.isdir(d)          # m2 still needs it
    assert m2.run(_ctrl(), _traj(), 0.05).ok
    m2.close()
    assert not os.path.exists(d) and d not in fmu_instance.extraction_dirs()


def test_extraction_removed_behind_our_back_is_restored(tmp_path):
    """A temp cleaner deleting the shared directory: the next instance extracts it again, and
    the directory is still removed when the last instance closes."""
    import shutil
    from nwmr_cosim.fmi.plant import bundled_fmu
    fmu = shutil.copy(bundled_fmu(2), tmp_path / "plant.fmu")   # no other test shares it
    m1 = Master(fmu)
    d = m1.instance.unzip_dir
    shutil.rmtree(d)
    m2 = Master(fmu)
    assert m2.instance.unzip_dir == d and os.path.isdir(d)
    assert m2.run(_ctrl(), _traj(), 0.05).ok
    m1.close()
    assert os.path.isdir(d)
    m2.close()
    assert not os.path.exists(d)


def _ctrl():
    from nwmr_cosim.controllers import make_controller
    return make_controller("CKC")


def _traj():
    from nwmr_cosim.laws.trajectories import make_trajectory
    return make_trajectory("circle")


def _leftovers(tmp):
    return sorted(p.name for p in Path(tmp).iterdir() if p.name.startswith("nwmr-fmu-"))


@pytest.mark.slow
def test_extraction_removed_at_exit_of_process_and_of_pool_workers(tmp_path):
    """Instances never closed (a sweep's per-process cache): the main process and each worker
    (fork and spawn pools) leave no extracted directory behind."""
    from nwmr_cosim.fmi.plant import bundled_fmu
    bundled_fmu(2), bundled_fmu(3)            # built before, so TMPDIR holds only extractions
    script = tmp_path / "pool.py"
    script.write_text(textwrap.dedent("""
        import concurrent.futures as cf, json, multiprocessing as mp, os, tempfile
        from nwmr_cosim.sim.master import Master
        from nwmr_cosim.fmi import instance as fmu_instance
        KEEP, WORKER = [], []

        def work(i):
            if not WORKER:            # a worker's per-process cache, never closed
                WORKER.append(Master(fmi_version=2 + i % 2))
            return fmu_instance.extraction_dirs()

        def workers_left():
            mine = f"nwmr-fmu-{os.getpid()}-"
            return [d for d in os.listdir(tempfile.gettempdir())
                    if d.startswith("nwmr-fmu-") and not d.startswith(mine)]

        if __name__ == "__main__":
            KEEP.append(Master())
            seen = list(fmu_instance.extraction_dirs())
            left = {}
            for method in ("fork", "spawn"):
                with cf.ProcessPoolExecutor(2, mp_context=mp.get_context(method)) as ex:
                    for dirs in ex.map(work, range(4)):
                        seen += dirs
                left[method] = workers_left()      # before any other process could sweep
                # a forked worker must not remove the parent's directory it inherited
                assert os.path.isdir(KEEP[0].instance.unzip_dir), method
            print(json.dumps([len(set(seen)), left]))
    """))
    e = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp_path))
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       cwd=str(ROOT), env=e, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    n_seen, left = json.loads(p.stdout.strip().splitlines()[-1])
    assert n_seen >= 3                    # the main process's and the workers' own
    assert left == {"fork": [], "spawn": []}
    assert _leftovers(tmp_path) == []


@pytest.mark.slow
def test_stale_extraction_of_a_killed_process_is_removed(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"nwmr-fmu-{dead.pid}-abc"
    (stale / "binaries").mkdir(parents=True)
    alive = tmp_path / f"nwmr-fmu-{os.getpid()}-xyz"      # a live process's: kept
    alive.mkdir()
    _run("""
        from nwmr_cosim.sim.master import Master
        Master().close()
    """, env={"TMPDIR": str(tmp_path)})
    assert not stale.exists()
    assert alive.exists()


def test_the_stale_sweep_goes_on_in_a_forked_child_and_is_over_when_the_process_ends(tmp_path):
    """The command's first extraction lists the temp dir (20-30 ms when crowded) in a forked
    child, not on its way to its first run (core.signals.remove_stale_tempdirs_aside, with
    sweep_aside on), and waits for that child at its exit: the stale folder is gone once the
    process ended. A library caller's process does it in place."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"nwmr-fmu-{dead.pid}-abc"
    (stale / "binaries").mkdir(parents=True)
    for command in (True, False):
        (stale / "binaries").mkdir(parents=True, exist_ok=True)
        out = _run(f"""
            import json, os
            from nwmr_cosim.core import signals
            from nwmr_cosim.sim.master import Master
            if {command}:
                signals.sweep_aside()        # as the command (cli.main) does
            Master().close()
            kids = [pid for owner, pid in signals._SWEEPERS if owner == os.getpid()]
            print(json.dumps([len(kids), os.getpid() not in kids]))
        """, env={"TMPDIR": str(tmp_path)})
        # a library caller's process (not the command) sweeps in place: no hidden child
        assert json.loads(out.strip().splitlines()[-1]) == [1 if command else 0, True]
        assert not stale.exists()


def test_with_another_thread_alive_the_stale_sweep_is_done_in_place(tmp_path):
    """A fork copies the locks other threads hold: with a second thread, the sweep is done
    by the calling process itself, before the call returns."""
    import threading
    from nwmr_cosim.core import signals
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"nwmr-fmu-{dead.pid}-abc"
    stale.mkdir()
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, args=(30,))
    t.start()
    saved = signals._ASIDE[0]
    signals.sweep_aside()
    try:
        assert signals.remove_stale_tempdirs_aside("nwmr-fmu-", tmp_path) is None
        assert not stale.exists()
    finally:
        signals.sweep_aside(saved)
        stop.set()
        t.join()


# --------------------------------------------------------------------------------------------
# the instance API itself
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("version", [2, 3])
def test_instance_state_roundtrip_and_typed_parameters(version):
    from nwmr_cosim.fmi.plant import bundled_fmu
    with fmu_instance.open_fmu(bundled_fmu(version), "cs", "plant") as inst:
        assert isinstance(inst, (fmu_instance.FMI2Instance, fmu_instance.FMI3Instance))
        assert inst.fmi_version == version
        inst.initialize(0.0, None, {"v0": 0.3, "n_substeps": 3, "x0": 0.1})
        vr = [inst.vr(k) for k in ("x", "y", "phi", "v", "omega")]
        inst.set_real([inst.vr("tau_R"), inst.vr("tau_L")], [0.01, 0.02])
        state = inst.get_state()
        blob = inst.serialize_state(state)
        for k in range(5):
            inst.do_step(k * 0.01, 0.01)
        y1 = inst.get_real(vr)
        inst.set_state(state)
        for k in range(5):
            inst.do_step(k * 0.01, 0.01)
        assert inst.get_real(vr) == y1                         # bit for bit
        s2 = inst.deserialize_state(blob)
        inst.set_state(s2)
        for k in range(5):
            inst.do_step(k * 0.01, 0.01)
        assert inst.get_real(vr) == y1
        inst.free_state(state)
        # the integer parameter went through the Integer setter (a Real one would be refused)
        inst.reset()
        with pytest.raises(FMUError, match="n_substeps"):
            inst.initialize(0.0, None, {"n_substeps": 0})
        with pytest.raises(UserError, match="nope"):
            inst.set_values({"nope": 1.0})


@pytest.mark.parametrize("version", [2, 3])
def test_set_values_plans_are_reused_with_new_values(version):
    """set_values remembers how it sets a sequence of names (issue 29); a later call with the
    same names and other values, or the names in another order, sets those values; a bad
    integer set through a plan is still refused by name."""
    from nwmr_cosim.fmi.plant import bundled_fmu
    with fmu_instance.open_fmu(bundled_fmu(version), "cs", "plant") as inst:
        vr = [inst.vr("x0"), inst.vr("v0")]
        for values in ({"x0": 0.1, "v0": 0.2, "n_substeps": 2}, {"x0": 0.3, "v0": 0.4, "n_substeps": 3},
                       {"n_substeps": 1, "v0": 0.5, "x0": 0.6}):
            inst.reset()
            inst.initialize(0.0, None, values)          # set_values, then initialisation
            assert inst.get_real(vr) == [values["x0"], values["v0"]]
        assert len(inst._plans) == 2                # noqa: SLF001 - the memo this test is about
        inst.reset()
        with pytest.raises(FMUError, match="n_substeps = 0 is out of range"):
            inst.initialize(0.0, None, {"x0": 0.3, "v0": 0.4, "n_substeps": 0})


def test_raw_status_check_names_call_time_and_log():
    from nwmr_cosim.fmi.plant import bundled_fmu
    with fmu_instance.open_fmu(bundled_fmu(2), "cs", "plant") as inst:
        inst.initialize(0.0, None, {})
        inst.log_message(3, b"cat", b"hello from the FMU")
        with pytest.raises(FMUError, match=r"fmi2DoStep returned error at t = 1\.25 s: .*hello from the FMU"):
            inst.check("fmi2DoStep", 3, 1.25)
        inst.check("fmi2DoStep", 1, 0.0)          # Warning passes


@pytest.mark.slow
def test_stiff_plant_diverging_at_t0_suggests_n_substeps():
    """Issue 12 item 10: large in-range friction on a small wheel (c_v = 100, r = 2 mm) blows
    the RK4 sub-steps up at t = 0; the message says n_substeps can be raised, and raising it does make the run go."""
    from nwmr_cosim.controllers import make_controller
    from nwmr_cosim.laws.trajectories import make_trajectory
    with Master() as m:
        res = m.run(make_controller("CKC"), make_trajectory("circle"), 0.5, parameters={"c_v": 100.0, "r": 0.002})
        assert not res.ok and res.fail_time == 0.0
        assert "non-finite" in res.fail_reason
        assert "raise the plant parameter n_substeps" in res.fail_reason
        ok = m.run(make_controller("CKC"), make_trajectory("circle"), 0.5,
                   parameters={"c_v": 100.0, "r": 0.002, "n_substeps": 100000})
        assert ok.ok, ok.fail_reason
        # a controller's non-finite torque at t = 0 is not the plant's stiffness: no hint
        bad = m.run(_NaNController(), make_trajectory("circle"), 0.5)
    assert not bad.ok and "non-finite torque" in bad.fail_reason
    assert "n_substeps" not in bad.fail_reason


class _NaNController:
    name = "NAN"

    def reset(self):
        pass

    def step(self, t, x, y, phi, v, omega, ref):
        return float("nan"), 0.0

    def diagnostics(self):
        return {}


# --------------------------------------------------------------------------------------------
# pythonfmu's binary frees its interpreter state twice at exit unless we let go of it
# --------------------------------------------------------------------------------------------
_PYTHONFMU_EXIT = r'''
import sys
import nwmr_cosim.fmi.instance as instance
from nwmr_cosim.fmi.controller import FMUController
if sys.argv[2] == "keep":      # the control: what the process did before the work-around
    instance._drop_pythonfmu_global = lambda fmu: None
for _ in range(2):
    fc = FMUController(sys.argv[1]); fc.reset(); fc.close()
print("ok")
'''


def _valgrind_errors_in(stderr, library):
    """valgrind's invalid reads, writes and frees whose stack passes through ``library``."""
    blocks = re.split(r"^==\d+== ?$", stderr, flags=re.M)
    return [b for b in blocks if "Invalid" in b and library in b]


@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not on PATH (Debian: apt-get install valgrind)")
def test_a_process_that_ran_a_pythonfmu_fmu_exits_without_a_use_after_free(ckc_fmu, tmp_path):
    """CI saw 'corrupted double-linked list' (exit -6) at the exit of a process that had run
    the pythonfmu CKC FMU: its finalizePythonInterpreter destructor assigns a static
    shared_ptr that the C++ static destructors already freed. valgrind shows it every time;
    the control run (work-around switched off) shows that the check sees it."""
    script = tmp_path / "exit.py"
    script.write_text(_PYTHONFMU_EXIT)
    python = os.path.realpath(sys.executable)        # valgrind must run Python, not a shim
    e = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONMALLOC="malloc")
    found = {}
    for mode in ("drop", "keep"):
        p = subprocess.run(["valgrind", "-q", python, str(script), str(ckc_fmu), mode],
                           capture_output=True, text=True, cwd=str(ROOT), env=e, timeout=900)
        if mode == "drop":      # the control may abort at exit: that is the bug
            assert p.returncode == 0 and "ok" in p.stdout, p.stderr[-3000:]
        found[mode] = _valgrind_errors_in(p.stderr, "NWMR_CKC.so")
    assert found["drop"] == [], found["drop"][0]
    assert any("finalizePythonInterpreter" in b for b in found["keep"]), "the control run shows no error"


def test_instances_alive_at_exit_are_freed_before_the_interpreter_finalizes(monkeypatch):
    """A Ctrl-C during `analyze` once ended in "Fatal Python error: PyThreadState_Get" after
    the command's line: an instance still alive was freed by __del__ while the interpreter was
    finalizing, and fmpy's Python callbacks (freeMemory, the logger) cannot run then. Now the
    exit frees every live instance first (an atexit handler), and __del__ does nothing once
    the interpreter is finalizing."""
    import weakref
    from nwmr_cosim.fmi.plant import bundled_fmu
    # a registry of this test's own: the process's other instances (cached Masters) stay alive
    monkeypatch.setattr(fmu_instance, "_LIVE", weakref.WeakSet())
    inst = fmu_instance.open_fmu(bundled_fmu(2), kind="cs", instance_name="left-alive")
    inst.initialize()
    assert inst in fmu_instance._LIVE
    assert list(fmu_instance._LIVE) == [inst]
    fmu_instance._free_live()                       # what the exit runs
    assert inst.fmu is None
    inst.close()
    # the handler is registered, after the extraction's removal (atexit runs last-in first)
    src = Path(fmu_instance.__file__).read_text()
    assert src.index("atexit.register(_free_live)") > src.index("atexit.register(_remove_all)")
    # once finalizing, __del__ leaves the FMU alone
    other = fmu_instance.open_fmu(bundled_fmu(2), kind="cs", instance_name="at-finalization")
    freed = []
    monkeypatch.setattr(type(other), "free", lambda self: freed.append(self))
    monkeypatch.setattr(sys, "is_finalizing", lambda: True)
    other.__del__()
    assert freed == []
    monkeypatch.setattr(sys, "is_finalizing", lambda: False)
    other.__del__()
    assert freed == [other]
    monkeypatch.undo()
    other.close()


# --------------------------------------------------------------------------------------------
# the model description's copy in the cache
# --------------------------------------------------------------------------------------------
def _described(md):
    return (md.fmiVersion, md.modelName, md.guid, md.coSimulation.modelIdentifier,
            [(v.name, v.valueReference, v.causality, v.variability, v.start)
             for v in md.modelVariables])


@pytest.fixture
def fmu_copy(tmp_path, monkeypatch):
    """A copy of the bundled plant FMU, with an empty cache directory of its own."""
    from nwmr_cosim.fmi.plant import bundled_fmu
    path = tmp_path / "plant.fmu"
    shutil.copyfile(bundled_fmu(2), path)
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(tmp_path / "cache"))
    return path


def test_a_description_read_once_comes_from_its_copy_with_the_same_content(fmu_copy,
                                                                           monkeypatch):
    first = fmu_description.read_description(fmu_copy)

    def no_parse(path):
        raise AssertionError("parsed again")
    monkeypatch.setattr(fmu_description, "read_model_description", no_parse)
    again = fmu_description.read_description(fmu_copy)
    assert again is not first and _described(again) == _described(first)
    assert len(list((fmu_copy.parent / "cache" / "descriptions").glob("*.pickle"))) == 1


def test_a_changed_fmu_or_a_damaged_copy_is_parsed_again(fmu_copy, monkeypatch):
    fmu_description.read_description(fmu_copy)
    copies = fmu_copy.parent / "cache" / "descriptions"
    (copy,) = copies.glob("*.pickle")
    parsed, real = [], fmu_description.read_model_description

    def counted(path):
        parsed.append(path)
        return real(path)
    monkeypatch.setattr(fmu_description, "read_model_description", counted)
    data = bytearray(copy.read_bytes())
    data[-10] ^= 1                                  # one flipped bit in the pickle
    copy.write_bytes(bytes(data))
    fmu_description.read_description(fmu_copy)
    assert len(parsed) == 1                         # damaged: parsed, and written again
    fmu_description.read_description(fmu_copy)
    assert len(parsed) == 1
    st = fmu_copy.stat()
    os.utime(fmu_copy, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))   # rebuilt, say
    fmu_description.read_description(fmu_copy)
    assert len(parsed) == 2 and len(list(copies.glob("*.pickle"))) == 2


def _restored(src, dst, change=None):
    """The FMU src written to dst stored (no compression), its modelDescription.xml with
    `change` (old, new) of the same length: two such archives have the same size."""
    import zipfile
    with zipfile.ZipFile(src) as z:
        entries = [(i.filename, z.read(i.filename)) for i in z.infolist()]
    with zipfile.ZipFile(dst, "w", zipfile.ZIP_STORED) as z:
        for name, data in entries:
            if name == "modelDescription.xml" and change:
                assert change[0] in data and len(change[0]) == len(change[1])
                data = data.replace(change[0], change[1], 1)
            z.writestr(zipfile.ZipInfo(name, (2020, 1, 1, 0, 0, 0)), data)


def test_an_fmu_replaced_in_place_with_its_size_and_mtime_kept_is_parsed_again(fmu_copy,
                                                                             tmp_path):
    """The copy's key is not the stat alone: another FMU written over the file in place (the
    same inode), of the same size, its mtime set back (cp -p, rsync --inplace), must give its
    own description, not the cached one of the file before (another FMU's variables)."""
    a, b = tmp_path / "a.fmu", tmp_path / "b.fmu"
    _restored(fmu_copy, a)
    _restored(fmu_copy, b, change=(b'start="4.5"', b'start="4.6"'))
    assert a.stat().st_size == b.stat().st_size
    shutil.copyfile(a, fmu_copy)
    before = fmu_description.read_description(fmu_copy)
    st = fmu_copy.stat()
    with open(fmu_copy, "r+b") as fh:               # in place: the same inode
        fh.write(b.read_bytes())
    os.utime(fmu_copy, ns=(st.st_atime_ns, st.st_mtime_ns))
    now = fmu_copy.stat()
    assert (now.st_ino, now.st_size, now.st_mtime_ns) == (st.st_ino, st.st_size, st.st_mtime_ns)
    after = fmu_description.read_description(fmu_copy)
    assert _described(after) != _described(before)
    assert _described(after) == _described(fmu_description.read_model_description(str(b)))


def test_at_most_so_many_description_copies_are_kept(fmu_copy, monkeypatch):
    monkeypatch.setattr(fmu_description, "DESCRIPTIONS_KEPT", 3)
    st = fmu_copy.stat()
    for k in range(5):
        os.utime(fmu_copy, ns=(st.st_atime_ns, st.st_mtime_ns + k * 10**9))
        fmu_description.read_description(fmu_copy)
    assert len(list((fmu_copy.parent / "cache" / "descriptions").glob("*.pickle"))) == 3
