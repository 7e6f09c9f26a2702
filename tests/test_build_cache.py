"""Cached builds are verified by their sha256 and rebuilt when damaged (issue 28, item 16: a
corrupted plant FMU in the cache was never rebuilt, and every command named an FMU the user
never gave)."""

import zipfile

import pytest

from nwmr_cosim.fmi import plant


def _counting_builder(path, content=b"built"):
    calls = []

    def build():
        calls.append(1)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_bytes(content + bytes([len(calls)]))
        tmp.replace(path)
    return build, calls


def test_a_verified_build_is_used_and_a_damaged_one_rebuilt(tmp_path):
    path = tmp_path / "c" / "X.fmu"
    build, calls = _counting_builder(path)
    assert plant.verified_build(path, build) == path and len(calls) == 1
    assert plant.is_verified(path)
    plant.verified_build(path, build)
    assert len(calls) == 1                                   # whole: not built again
    path.write_bytes(b"garbage")                             # damaged on disk
    assert not plant.is_verified(path)
    plant.verified_build(path, build)
    assert len(calls) == 2 and path.read_bytes() == b"built\x02" and plant.is_verified(path)
    (path.with_name(path.name + ".sha256")).unlink()         # no record: rebuilt too
    plant.verified_build(path, build)
    assert len(calls) == 3


def test_a_failed_build_leaves_the_entry_unverified(tmp_path):
    path = tmp_path / "X.fmu"

    def boom():
        path.write_bytes(b"half")
        raise OSError(28, "No space left on device")
    with pytest.raises(OSError):
        plant.verified_build(path, boom)
    assert not plant.is_verified(path)


def test_the_bundled_plant_is_rebuilt_when_its_cached_file_is_damaged(tmp_path, monkeypatch):
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(tmp_path / "cache"))
    calls = []

    def fake_build(fmi_version, d, platforms=None):
        calls.append(fmi_version)
        d.mkdir(parents=True, exist_ok=True)
        (d / f"NWMRPlant-fmi{fmi_version}.fmu").write_bytes(b"fmu %d" % len(calls))
    monkeypatch.setattr(plant, "build_fmu", fake_build)
    p = plant.bundled_fmu(2)
    assert calls == [2]
    assert plant.bundled_fmu(2) == p and calls == [2]
    p.write_bytes(p.read_bytes()[:3])                       # truncated by a crash, a full disk
    assert plant.bundled_fmu(2) == p and calls == [2, 2]    # before: used as it was, for ever
    assert p.read_bytes() == b"fmu 2"


def test_a_native_fmu_in_the_cache_is_rebuilt_when_damaged(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from nwmr_cosim.sim import native_controllers
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(tmp_path / "cache"))
    calls = []

    def build(model, tmp, fmi_version):
        calls.append(1)
        with open(tmp, "wb") as fh:
            fh.write(b"native")
    model = SimpleNamespace(model_identifier="NWMR_T")
    p = native_controllers.build_cached(model, "k1", 2, build)
    assert native_controllers.build_cached(model, "k1", 2, build) == p and len(calls) == 1
    p.write_bytes(b"")
    assert native_controllers.build_cached(model, "k1", 2, build) == p and len(calls) == 2
    assert p.read_bytes() == b"native"
    assert not [f for f in p.parent.iterdir() if f.name.endswith(".fmu") and f != p]


@pytest.mark.slow
def test_a_real_damaged_plant_fmu_is_rebuilt_and_runs(tmp_path, monkeypatch):
    from nwmr_cosim.sim.master import Master
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(tmp_path / "cache"))
    p = plant.bundled_fmu(2)
    with open(p, "r+b") as fh:                     # flip bytes in the middle of the archive
        fh.seek(p.stat().st_size // 2)
        fh.write(b"\0" * 64)
    p2 = plant.bundled_fmu(2)
    assert p2 == p and plant.is_verified(p)
    assert zipfile.ZipFile(p).testzip() is None
    Master(p).close() if hasattr(Master, "close") else Master(p)
