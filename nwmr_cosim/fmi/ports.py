"""The port names of the exported FMUs (controller, reference, disturbance, closed loop).

The plant's own variable table is ``fmu_build.plant_variables``; these are the signals an exported
controller reads and writes, in the order its FMU declares them. They are the same names as
the plant's outputs and inputs, so a controller FMU connects to the plant FMU by name.
"""

PLANT_SIGNALS = ("x", "y", "phi", "v", "omega")
REFERENCE_SIGNALS = ("x_r", "y_r", "phi_r", "v_r", "omega_r", "dv_r", "domega_r")
TORQUES = ("tau_R", "tau_L")
DISTURBANCES = ("F_d", "T_d")
STEP = 0.01          # s, the default communication step of the exported FMUs (paper Sect. 4.2)
# a disturbance that never ends (t_end = inf) is exported with this t_end (s): XML has no inf
T_END_NEVER = 1e300
