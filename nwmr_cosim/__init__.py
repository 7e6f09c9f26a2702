"""nwmr-cosim: FMI co-simulation of a nonholonomic wheeled mobile robot (NWMR).

Reproduces "Finite-time tracking control for nonholonomic wheeled mobile robot using adaptive
fast nonsingular terminal sliding mode" (AFNTSMDC) with the plant as a native FMU.
"""

__version__ = "0.1.0"
