"""The analysis's fixed settings: the plant cases, the paper's circle, the trims, the channels,
the margin and settling conventions. Plain values, no python-control: the front door's
functions check their arguments against these before python-control (and with it matplotlib)
is imported."""

__all__ = ["CASES", "CIRCLE", "TRIM_KINDS", "CHANNELS", "EPSW", "GM_LOWER_FLOOR", "SETTLING_BAND"]

CASES = {"nominal": {}, "payload": {"dm": 3.6, "dI": 0.01}}
CIRCLE = dict(radius=0.60, omega=0.70)   # the paper's circle, Sect. 4.3
TRIM_KINDS = ("straight", "circle")
CHANNELS = ("v", "omega")
EPSW = 1e-2            # rad/s: crossings below this are treated as static (DC)
GM_LOWER_FLOOR = 1e-3  # lower gain margins below -60 dB are DC artefacts of the double integrator
SETTLING_BAND = 0.02   # step_info / cascade settling band (fraction)
