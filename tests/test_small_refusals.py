"""The smaller faults of issue 21 (item 10), each refused in one line where it enters:

- user code calling numpy on a traced value: one line, not CasADi's 20-line FutureWarning first;
- a scenario description with a NUL, newline or other control character: refused when the
  scenario is read (it was written raw into report.md);
- a refused input (a bad plant FMU) creates no output folder and no lock file;
- the native reference FMU refuses omega = 0 at the setter, by its declared range (it failed
  later with "x_r became non-finite").
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from nwmr_cosim.cli import main
from nwmr_cosim.core.errors import FMUError, UserError
from nwmr_cosim.laws.trajectories import Circle
from nwmr_cosim.scenario.files import load_scenario

ROOT = Path(__file__).resolve().parents[1]

NUMPY_USER = '''
import sys
sys.path.insert(0, {examples!r})
import numpy as np
from kanayama_torque import KanayamaTorque


class NumpyThenFloat(KanayamaTorque):
    name = "NumpyThenFloat"

    def step(self, t, x, y, phi, v, omega, ref):
        tau = super().step(t, x, y, phi, v, omega, ref)
        s = np.sin(tau[0])                     # numpy on a traced value: CasADi warns
        return (tau[0] + 0.0 * float(s), tau[1])
'''


def test_numpy_on_a_traced_value_is_one_line(tmp_path):
    user = tmp_path / "np_user.py"
    user.write_text(NUMPY_USER.format(examples=str(ROOT / "examples")))
    p = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "export-controller",
                        f"{user}:NumpyThenFloat", "-o", str(tmp_path / "x.fmu")],
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
                       text=True, timeout=300, check=False)
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1, p.stderr            # before: 21 lines
    assert p.stderr.startswith("nwmr-cosim: error: NumpyThenFloat: the traced function differs")
    assert not (tmp_path / "x.fmu").exists()


@pytest.mark.parametrize("text,shown", [
    ("a\\u0000b", "'\\x00' at position 1"), ("two\\nlines", "'\\n' at position 3"),
    ("tab\\there", "'\\t' at position 3"), ("\\u001b[31mred", "'\\x1b' at position 0"),
    ("abc\\u202Efed", "'\\u202e' at position 3"), ("cr\\r", "'\\r' at position 2"),
])
def test_a_description_with_a_control_character_is_refused(tmp_path, capsys, text, shown):
    sc = tmp_path / "d.toml"
    sc.write_text(f'name = "d"\ndescription = "{text}"\nduration = 0.05\n'
                  'controllers = ["CKC"]\n')
    with pytest.raises(UserError) as e:
        load_scenario(str(sc))
    assert f"description holds the control character {shown}" in str(e.value), str(e.value)
    out = tmp_path / "o"
    assert main(["run", str(sc), "--no-plots", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "description holds" in err, err
    assert not out.exists()


def test_a_description_with_unicode_text_and_spaces_is_kept(tmp_path):
    sc = tmp_path / "d.toml"
    text = "Kreis \u00e0 0,7 rad/s \u2014 \u00a0charge 3,6 kg"
    sc.write_text(f'name = "d"\ndescription = "{text}"\nduration = 0.05\n'
                  'controllers = ["CKC"]\n', encoding="utf-8")
    assert load_scenario(str(sc)).description == text
    sc.write_text(f'name = "d"\ndescription = "{"x" * 2001}"\n', encoding="utf-8")
    with pytest.raises(UserError, match="2001 characters long; allowed: at most 2000"):
        load_scenario(str(sc))


def test_a_refused_plant_fmu_creates_no_output_folder(tmp_path, capsys):
    bad = tmp_path / "bad.fmu"
    bad.write_text("not a zip")
    cfg = tmp_path / "s.toml"
    cfg.write_text(f'base = "offset"\ncontrollers = ["CKC"]\nsamples = 2\nseed = 1\n'
                   f'fmu = "{bad}"\n[[distributions]]\nkey = "plant.dm"\ndist = "uniform"\n'
                   'low = 0.0\nhigh = 1.0\nunit = "kg"\n')
    for argv in (["run", "offset", "--no-plots", "--fmu", str(bad)],
                 ["paper", "--no-plots", "--fmu", str(bad)],
                 ["run", "offset", "--no-plots", "--fmu", str(tmp_path / "none.fmu")],
                 ["sweep", str(cfg), "--workers", "0"]):
        out = tmp_path / "out"
        assert main(argv + ["-o", str(out)]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "FMU" in err, err
        assert not out.exists(), (argv, list(out.iterdir()))     # before: a folder + lock


def test_circle_omega_zero_is_refused_by_the_same_rule_in_python():
    for w in (0.0, -0.0):
        with pytest.raises(UserError, match=r"omega = -?0.0 is out of range; allowed: non-zero"):
            Circle(omega=w)
    assert Circle(omega=-0.3).omega == -0.3


@pytest.mark.parametrize("version", [2, 3])
def test_the_reference_fmu_refuses_omega_zero_at_the_setter(tmp_path, version):
    from nwmr_cosim.export.fmus import export_reference
    from nwmr_cosim.fmi.instance import open_fmu
    f = export_reference("circle", tmp_path / "r.fmu", fmi_version=version)
    for w in (0.0, -0.0):
        inst = open_fmu(str(f), kind="cs", instance_name="ref")
        try:
            with pytest.raises(FMUError) as e:
                inst.initialize(start_time=0.0, parameters={"omega": w})
            msg = str(e.value)
            # the physical bound of issue 28 item 18 is declared too
            assert "Set" in msg and (f"omega = {w!r} is out of range; allowed: >= -100 and "
                                     "<= 100 and != 0") in msg, msg
            assert "non-finite" not in msg
        finally:
            try:
                inst.close()
            except FMUError:
                pass
    inst = open_fmu(str(f), kind="cs", instance_name="ref")      # a negative omega: clockwise
    try:
        inst.initialize(start_time=0.0, parameters={"omega": -0.3})
        inst.do_step(0.0, 0.01)
        assert inst.get_real([inst.vr("omega_r")])[0] == -0.3
    finally:
        inst.close()


def test_an_address_without_a_scheduler_creates_no_output_folder(tmp_path, capsys):
    import socket
    with socket.socket() as s:               # a port of this machine where nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = tmp_path / "s.toml"
    cfg.write_text('base = "offset"\ncontrollers = ["CKC"]\nsamples = 2\nseed = 1\n'
                   '[[distributions]]\nkey = "plant.dm"\ndist = "uniform"\n'
                   'low = 0.0\nhigh = 1.0\nunit = "kg"\n')
    addr = f"tcp://127.0.0.1:{port}"
    for argv in (["sweep", str(cfg), "--scheduler", addr, "--connect-timeout", "2"],
                 ["claims", "--periods", "0.01", "--varrho", "0.1", "--sensing", "exact",
                  "--scheduler", addr, "--connect-timeout", "2"]):
        out = tmp_path / "out"
        assert main(argv + ["-o", str(out)]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"--scheduler {addr}: cannot connect" in err, err
        assert not out.exists(), (argv, list(out.iterdir()))  # before: a folder + lock (+ identity)
