"""The messages a C-tool user reads name the functions of the FMI version the binary implements:
fmi3SetFloat64, fmi3GetInt32, fmi3DeserializeFMUState, fmi3GetContinuousStateDerivatives, ...
in FMI 3.0 binaries, fmi2SetReal, fmi2GetInteger, fmi2DeSerializeFMUstate, fmi2GetDerivatives,
... in FMI 2.0 ones (fmu_core.c takes its words from the version layer's table).

Two checks: the message strings in every exported binary's read-only data (an FMI 3 binary
holds no FMI 2 name and no FMI 2 type word, and the reverse), and the messages the plant
actually logs for refused calls, through fmpy.
"""

import re
import struct
import zipfile

import pytest

# words of one version that must not appear in the other's message strings
FMI2_ONLY = re.compile(r"fmi2[A-Z]|GetReal|SetReal|GetInteger|SetInteger|DeSerialize|FMUstate|"
                       r"GetDerivatives|^Real$|^Integer$")
FMI3_ONLY = re.compile(r"fmi3[A-Z]|Float64|Int32|Deserialize|FMUState|StateDerivatives")
# names each binary's messages must contain (every FMU: variable access, FMU state); the type
# words alone ("Real", "Float64") are checked in the logged messages: the linker may store them
# as the tail of "fmi2GetReal", "fmi3GetFloat64"
EXPECTED = {2: {"fmi2SetReal", "fmi2GetReal", "fmi2GetInteger", "fmi2SetInteger",
                "fmi2DeSerializeFMUstate", "fmi2DoStep"},
            3: {"fmi3SetFloat64", "fmi3GetFloat64", "fmi3GetInt32", "fmi3SetInt32",
                "fmi3DeserializeFMUState", "fmi3DoStep"}}
PLANT_EXPECTED = {2: {"fmi2GetDerivatives", "fmi2SetContinuousStates"},
                  3: {"fmi3GetContinuousStateDerivatives", "fmi3SetContinuousStates"}}


def elf_rodata(blob):
    """The .rodata section of an ELF64 little-endian shared library (the string literals)."""
    assert blob[:4] == b"\x7fELF" and blob[4] == 2 and blob[5] == 1, "not an ELF64 LE binary"
    shoff, = struct.unpack_from("<Q", blob, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", blob, 0x3A)

    def section(i):
        name, _, _, _, off, size = struct.unpack_from("<IIQQQQ", blob, shoff + i * shentsize)
        return name, off, size
    _, stroff, _ = section(shstrndx)
    for i in range(shnum):
        name, off, size = section(i)
        end = blob.index(b"\0", stroff + name)
        if blob[stroff + name:end] == b".rodata":
            return blob[off:off + size]
    raise AssertionError("no .rodata section")


def message_strings(fmu):
    with zipfile.ZipFile(fmu) as z:
        binary = [n for n in z.namelist() if n.startswith("binaries/") and n.endswith(".so")]
        assert len(binary) == 1, binary
        rodata = elf_rodata(z.read(binary[0]))
    return {s.decode() for s in re.findall(rb"[\x20-\x7e]{3,}", rodata)}


@pytest.mark.exhaustive
@pytest.mark.slow
def test_binaries_speak_their_own_fmi_version(exported):
    fmus = [a for a in exported if a.kind != "ssp"]
    assert len(fmus) == 20
    for a in fmus:
        strings = message_strings(a.path)
        foreign = FMI2_ONLY if a.version == 3 else FMI3_ONLY
        bad = sorted(s for s in strings if foreign.search(s))
        assert not bad, f"{a.label}: message strings of the other FMI version: {bad}"
        want = EXPECTED[a.version] | (PLANT_EXPECTED[a.version] if a.kind == "plant" else set())
        assert want <= strings, f"{a.label}: missing {sorted(want - strings)}"


def test_the_checker_sees_foreign_names():
    """The patterns can fail: the old FMI 3 messages would have been caught."""
    old = ["%s must not be called in state %s", "SetReal", "unknown %s value reference %u", "Real",
           "DeSerializeFMUState: not a serialised state of this model (%zu bytes)", "GetDerivatives"]
    assert [s for s in old if FMI2_ONLY.search(s)] == ["SetReal", "Real", old[4], "GetDerivatives"]
    assert FMI3_ONLY.search("fmi3GetBinary: this FMU has no variables of that type")


@pytest.mark.parametrize("version", [2, 3])
def test_refused_calls_name_the_called_function(plant, version):
    from fmpy.fmi1 import FMICallException
    real, integer = ("fmi2SetReal", "Real") if version == 2 else ("fmi3SetFloat64", "Float64")
    p = plant(version, "cs")
    with pytest.raises(FMICallException):
        p.set(x=1.0)                                  # an output: refused
    assert f"variable x (value reference {p.vr['x']}) cannot be set" in p.messages()
    p.log.clear()
    with pytest.raises(FMICallException):
        (p.fmu.getReal if version == 2 else p.fmu.getFloat64)([10_000])
    assert p.messages() == f"unknown {integer} value reference 10000"
    p.log.clear()
    with pytest.raises(FMICallException):
        (p.fmu.getInteger if version == 2 else p.fmu.getInt32)([0])
    assert p.messages() == f"unknown {'Integer' if version == 2 else 'Int32'} value reference 0"
    p.log.clear()
    with pytest.raises(FMICallException):
        p.fmu.deserializeFMUState(b"nonsense")
    deser = "fmi2DeSerializeFMUstate" if version == 2 else "fmi3DeserializeFMUState"
    assert p.messages().startswith(f"{deser}: not a serialised state of this model")
    q = plant(version, "cs", init=False)
    with pytest.raises(FMICallException):
        q.step(0.0, 0.01)
    assert q.messages() == f"fmi{version}DoStep must not be called in state Instantiated"
    m = plant(version, "me", init=False)
    with pytest.raises(FMICallException):
        m.derivatives()
    der = "fmi2GetDerivatives" if version == 2 else "fmi3GetContinuousStateDerivatives"
    assert m.messages() == f"{der} must not be called in state Instantiated"
    assert real not in m.messages()
