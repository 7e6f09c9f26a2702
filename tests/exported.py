"""Test helper: every FMU and SSP the project exports (except the closed-loop container), in
FMI 2.0 and 3.0, written once into a directory.

No pytest in here: the session fixture ``exported`` (conftest.py) calls ``export_all``; the
ISO C, message-name and importer tests (test_iso_c.py, test_fmi_messages.py,
test_importers.py) read what it wrote.
"""

from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KANAYAMA = f"{ROOT / 'examples' / 'kanayama_torque.py'}:KanayamaTorque"
CONTROLLERS = ("CKC", "RSMKC", "CSMDC", "AFNTSMDC")
REFERENCES = ("circle", "line", "figure_eight")
VERSIONS = (2, 3)
# the SSPs: (scenario, controller); "disturbance" adds the disturbance component
SSPS = (("offset", "AFNTSMDC"), ("disturbance", "AFNTSMDC"))


@dataclass(frozen=True)
class Artefact:
    """One exported file.

    Attributes:
        kind: "plant", "controller", "user-controller", "reference", "disturbance" or "ssp".
        name: controller / trajectory / scenario name ("NWMRPlant", "NWMRDisturbance").
        version: FMI version of the FMUs (inside, for an SSP).
        path: the .fmu or .ssp.
    """
    kind: str
    name: str
    version: int
    path: Path

    @property
    def label(self):
        return f"{self.kind}:{self.name}:fmi{self.version}"


def export_all(outdir):
    """Export every artefact into outdir; returns the list of Artefact (FMUs first, then SSPs)."""
    from nwmr_cosim.export.fmus import export_controller, export_disturbance, export_reference
    from nwmr_cosim.fmi.plant import bundled_fmu
    from nwmr_cosim.scenario.scenario import builtin
    from nwmr_cosim.export.ssp import export_ssp
    outdir = Path(outdir)
    out = []
    for v in VERSIONS:
        d = outdir / f"fmi{v}"
        d.mkdir(parents=True, exist_ok=True)
        out.append(Artefact("plant", "NWMRPlant", v, Path(bundled_fmu(v))))
        for c in CONTROLLERS:
            out.append(Artefact("controller", c, v, export_controller(c, d / f"{c}.fmu", fmi_version=v)))
        out.append(Artefact("user-controller", "KanayamaTorque", v,
                            export_controller(KANAYAMA, d / "KanayamaTorque.fmu", fmi_version=v)))
        for r in REFERENCES:
            out.append(Artefact("reference", r, v, export_reference(r, d / f"Reference_{r}.fmu", fmi_version=v)))
        out.append(Artefact("disturbance", "NWMRDisturbance", v,
                            export_disturbance(builtin("disturbance").disturbances,
                                               d / "NWMRDisturbance.fmu", fmi_version=v)))
    for v in VERSIONS:
        for sc, ctrl in SSPS:
            out.append(Artefact("ssp", sc, v, export_ssp(sc, outdir / f"fmi{v}" / f"{sc}.ssp",
                                                         controller=ctrl, fmi_version=v)))
    return out
