"""The paper's four controllers (Sect. 3 and 4.1), one module each.

    make_controller("AFNTSMDC", rho=0.7)   # paper defaults for everything else
    CONTROLLERS == ("CKC", "RSMKC", "CSMDC", "AFNTSMDC")

API of every controller (docs/architecture.md): ``step(t, x, y, phi, v, omega, ref) ->
(tau_R, tau_L)`` in N.m, ``reset()``, ``diagnostics() -> dict[str, float]``, ``name``,
``period`` (0.01 s), ``params()``.

Examples
--------
>>> from nwmr_cosim.controllers import make_controller, CONTROLLERS
>>> CONTROLLERS
('CKC', 'RSMKC', 'CSMDC', 'AFNTSMDC')
>>> ctrl = make_controller("AFNTSMDC")
>>> ctrl.period, ctrl.STATE_VARS          # s, the discrete state a native FMU keeps
(0.01, ('c_hat1', 'c_hat2', 'c_hat3', 'c_hat4'))
>>> from nwmr_cosim.laws.trajectories import make_trajectory
>>> ref = make_trajectory("circle").sample(0.0)
>>> tau_R, tau_L = ctrl.step(0.0, 0.0, -0.05, 0.0, 0.0, 0.0, ref)   # N.m
>>> round(tau_R, 6), round(tau_L, 6)
(4.696512, 0.918219)
"""

from __future__ import annotations

import inspect

from ..core.errors import UserError, UserTypeError
from .afntsmdc import AFNTSMDC
from .ckc import CKC
from .csmdc import CSMDC
from .pi import PIVelocityLoop
from .rsmkc import RSMKC

__all__ = ["CONTROLLERS", "make_controller", "CKC", "RSMKC", "CSMDC", "AFNTSMDC",
           "PIVelocityLoop"]

_CLASSES = {"CKC": CKC, "RSMKC": RSMKC, "CSMDC": CSMDC, "AFNTSMDC": AFNTSMDC}
CONTROLLERS = tuple(_CLASSES)


def make_controller(name, **params):
    """Build a controller by name with the paper's gains, or yours.

    Parameters
    ----------
    name : str
        CKC, RSMKC, CSMDC or AFNTSMDC (case-insensitive).
    **params
        Constructor parameters (gains, ``period`` in s, the literal-form switches); each is
        checked against the class's ``RANGES``.

    Returns
    -------
    ControllerBase
        ``step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L)`` in N.m, one call per sample.
        An unknown name or parameter, or a value out of range, raises UserError listing what
        is allowed.
    """
    if not isinstance(name, str):
        raise UserTypeError(f"name = {name!r:.60} is not a string; allowed: {', '.join(CONTROLLERS)}")
    cls = _CLASSES.get(name.upper())
    if cls is None:
        raise UserError(f"controller = {name!r} is unknown; allowed: {', '.join(CONTROLLERS)}")
    allowed = list(inspect.signature(cls).parameters)
    unknown = [k for k in params if k not in allowed]
    if unknown:
        raise UserError(f"{cls.name}: unknown parameter {', '.join(unknown)}; allowed: "
                        f"{', '.join(allowed)}")
    return cls(**params)
