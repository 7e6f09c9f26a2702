"""The paper's laws, independent of FMI: reference trajectories (16)-(17), the error model
(14)-(24), the disturbance source (61), and the metrics of recorded signals."""
