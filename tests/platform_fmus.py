"""Native FMUs of every kind with every platform this machine can build (issue 26), for the
tests that read or run the binaries (tests/test_platforms.py, the cross-platform runs).

    fmus = build_platform_fmus(tmp_dir)    # {(kind, fmi_version): Path}, kind: plant, controller, loop
    tools_line(...)                          # the one-line skip reason of a missing tool

Each FMU is built with the platforms whose compiler is installed; what is left out is listed in
its documentation/platforms.txt (and the tests skip what they cannot read).
"""

import shutil
import zipfile

from fmu_build.build import BY_NAME, PLATFORMS, compiler_for

KINDS = ("plant", "controller", "loop")


def available_platforms():
    """The platforms whose compiler is installed here (PLATFORMS order)."""
    return tuple(p.name for p in PLATFORMS if shutil.which(compiler_for(p)))


def missing_tool(*tools):
    """None, or the one-line reason naming the first tool of `tools` not on PATH."""
    for t in tools:
        if shutil.which(t) is None:
            return f"{t} is not installed (.ci/run installs it)"
    return None


def build_platform_fmus(outdir, kinds=KINDS, versions=(2, 3)):
    """{(kind, fmi_version): path}: the FMUs, each with every available platform."""
    from nwmr_cosim.export.closed_loop import export_closed_loop
    from nwmr_cosim.export.fmus import export_controller
    from nwmr_cosim.fmi.plant import build_fmus
    plats = available_platforms()
    out = {}
    for v in versions:
        d = outdir / f"fmi{v}"
        if "plant" in kinds:
            out["plant", v] = build_fmus(d, platforms=plats)[v - 2]
        if "controller" in kinds:
            out["controller", v] = export_controller("AFNTSMDC", d / "AFNTSMDC.fmu", fmi_version=v,
                                                     platforms=plats)
        if "loop" in kinds:
            out["loop", v] = export_closed_loop("offset", d / "offset.fmu", fmi_version=v, platforms=plats)
    return out


def binaries(fmu):
    """{platform name: (member name, bytes)} of the binaries in an FMU, by the standard folders."""
    v = 3 if b'fmiVersion="3.0"' in zipfile.ZipFile(fmu).read("modelDescription.xml") else 2
    folders = {p.folder(v): p.name for p in BY_NAME.values()}
    out = {}
    with zipfile.ZipFile(fmu) as z:
        for n in z.namelist():
            parts = n.split("/")
            if len(parts) == 3 and parts[0] == "binaries" and parts[1] in folders and parts[2]:
                out[folders[parts[1]]] = (n, z.read(n))
    return out
