"""What one run is: the Scenario dataclass, the built-in experiments, TOML I/O and the value
rules shared by TOML and CLI."""
