"""The FMI layer: the one FMU-instance layer, the FMI 2 logger, the bundled plant FMU, the C
trampoline of the hot loop, the controller FMU stepped like a Python controller, and the port
names of the exported FMUs."""
