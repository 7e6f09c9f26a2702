"""Everything a run can be exported as: controller, reference and disturbance FMUs (native C or
pythonfmu), the closed loop as SSP and as one container FMU, and the CasADi code generation."""
