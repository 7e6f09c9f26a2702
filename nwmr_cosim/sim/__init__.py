"""Simulation: the closed-loop engine, the sensor stage, the Master (plant FMU + contract,
recorder), the runner (scenario -> one run) and the native-controller backend."""
