"""What a claims map is made of by default, and how its margins read.

The default grid (controller periods x boundary layers x sensing), the paper's own point
(Sect. 4.2 period, Remark 3 layer, exact state), the controllers with a boundary layer, the
record store's file name, and ``format_margin``: margins are signed, in the metric's SI unit
(claims.json), and read by people in cm / rad / s (claims.md, the heat maps).
"""

from __future__ import annotations

from ..paper.tables import margin_text

__all__ = ["DEFAULT_PERIODS", "DEFAULT_VARRHO", "SENSING", "ENCODER_CPR", "PAPER_POINT",
           "LAYER_CONTROLLERS", "STORE_NAME", "DEFAULT_BAND_FACTORS", "format_margin"]

DEFAULT_PERIODS = (0.01, 0.005, 0.002, 0.001)      # s
DEFAULT_VARRHO = (0.04, 0.1, 0.2, 0.4)             # boundary-layer thickness of (55)
SENSING = ("exact", "encoder")
ENCODER_CPR = 2048                                 # counts per wheel revolution
PAPER_POINT = (0.01, 0.04, "exact")                # Sect. 4.2 period, Remark 3 layer, state
LAYER_CONTROLLERS = ("CSMDC", "AFNTSMDC")          # the ones with a boundary layer
STORE_NAME = "runs.jsonl"
# the settling band as a dimension: factors of the scenario's bands (5 mm, 5 mm, 0.01 rad);
# the paper does not define its settling time, so no one band is the paper's
DEFAULT_BAND_FACTORS = (0.5, 1.0, 2.0)


def format_margin(m, unit):
    """A margin for people: x_e/y_e in cm, phi_e in rad, times in s; +inf/-inf/nan as text.

    ``paper.tables.margin_text`` (the one formatter of report.md and claims.md), also for a
    margin that a JSON file holds as a string ("inf", "nan").

    Parameters
    ----------
    m : float, str or None
        Signed margin in the metric's SI unit.
    unit : str
        "m", "rad" or "s".

    Returns
    -------
    str
    """
    return margin_text(float(m) if isinstance(m, str) else m, unit)
