"""The compiled-object cache of the native builds (fmu_build/cache.py, issue 27 item 9): a
hit gives the bytes the compiler gives, the compiler is not run for it, and everything that
decides an object's bytes is in its key (source, included header, flags, compiler)."""

import os
import stat

import pytest

from fmu_build import build as B
from fmu_build import cache as C

SOURCE = '#include "k.h"\nint nwmr_k(void) { return K; }\n'


@pytest.fixture
def counting_gcc(tmp_path, monkeypatch):
    """A `gcc` first on PATH that logs every compile (-c) and runs the real gcc."""
    import shutil
    real = shutil.which("gcc")
    if real is None:
        pytest.skip("gcc is not installed")
    d = tmp_path / "bin"
    d.mkdir()
    log = tmp_path / "compiles.log"
    w = d / "gcc"
    w.write_text(f'#!/bin/sh\ncase " $* " in *" -c "*) echo x >> "{log}";; esac\nexec "{real}" "$@"\n')
    w.chmod(w.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", f"{d}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("NWMR_COSIM_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("NWMR_COSIM_OBJECT_CACHE", raising=False)
    return lambda: len(log.read_text().splitlines()) if log.exists() else 0


def _build(tmp_path, name, k=1, flags=()):
    src = tmp_path / f"src-{name}"
    src.mkdir(exist_ok=True)
    (src / "k.c").write_text(SOURCE)
    (src / "k.h").write_text(f"#define K {k}\n")
    root = tmp_path / f"fmu-{name}"
    B.compile_binaries(src, ["k.c"], root, "K", 3, "a test build", platforms=[B.HOST],
                       warnings=tuple(flags))
    return (root / "binaries" / B.BY_NAME[B.HOST].folder(3) / "K.so").read_bytes()


def test_a_hit_skips_the_compiler_and_gives_the_compilers_bytes(counting_gcc, tmp_path, monkeypatch):
    first = _build(tmp_path, "a")
    assert counting_gcc() == 1
    again = _build(tmp_path, "b")                 # another folder, the same source
    assert counting_gcc() == 1, "the cached object was compiled again"
    assert again == first
    monkeypatch.setenv("NWMR_COSIM_OBJECT_CACHE", "off")
    assert _build(tmp_path, "c") == first         # what the compiler gives without the cache
    assert counting_gcc() == 2


@pytest.mark.parametrize("change", ["header", "flags"])
def test_what_decides_the_bytes_is_in_the_key(counting_gcc, tmp_path, change):
    first = _build(tmp_path, "a")
    other = _build(tmp_path, "b", k=2) if change == "header" else _build(tmp_path, "b", flags=["-Wshadow"])
    assert counting_gcc() == 2
    if change == "header":
        assert other != first


def test_a_damaged_entry_is_compiled_again_and_replaced(counting_gcc, tmp_path):
    first = _build(tmp_path, "a")
    entries = list((tmp_path / "cache" / "objects").rglob("*.o"))
    assert len(entries) == 1
    data = bytearray(entries[0].read_bytes())
    data[-1] ^= 0xFF                                   # one bit of the object flipped on disk
    entries[0].write_bytes(bytes(data))
    assert _build(tmp_path, "b") == first
    assert counting_gcc() == 2
    assert C.ObjectCache(tmp_path / "cache" / "objects").get(entries[0].stem) is not None


def test_a_compile_error_is_the_compilers_message_and_nothing_is_stored(counting_gcc, tmp_path):
    src = tmp_path / "bad"
    src.mkdir()
    (src / "k.c").write_text('#include "missing.h"\nint f(void) { return 0; }\n')
    with pytest.raises(B.BuildError, match="missing.h"):
        B.compile_binaries(src, ["k.c"], tmp_path / "fmu", "K", 3, "a bad build", platforms=[B.HOST])
    assert not list((tmp_path / "cache").rglob("*.o"))


def test_the_key_ignores_the_build_folders_paths(tmp_path):
    env = dict(os.environ)
    keys = []
    for name in ("one", "two"):
        d = tmp_path / name
        d.mkdir()
        (d / "k.c").write_text(SOURCE)
        (d / "k.h").write_text("#define K 1\n")
        (d / "pins.h").write_text("/* pins */\n")
        keys.append(C.compile_key(["gcc", "-O2", f"-I{d}", "-include", str(d / "pins.h"),
                                   "-c", str(d / "k.c"), "-o", str(d / "k.o")], env))
    assert keys[0] is not None and keys[0] == keys[1]
    (tmp_path / "two" / "pins.h").write_text("/* other pins */\nint pinned;\n")
    assert C.compile_key(["gcc", "-O2", f"-I{tmp_path / 'two'}", "-include", str(tmp_path / "two" / "pins.h"),
                          "-c", str(tmp_path / "two" / "k.c"), "-o", "x.o"], env) != keys[0]
