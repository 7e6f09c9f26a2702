"""The sweep config the tests share: the offset experiment with a payload drawn uniformly from
0 to 4 kg, short runs; each test picks its controllers, sample count, seed and run length, and
may add distributions (TOML text appended)."""

PAYLOAD = '''
[[distributions]]
key = "plant.dm"
dist = "uniform"
low = 0.0
high = 4.0
unit = "kg"
'''


def sweep_toml(samples, seed, controllers=("CKC", "AFNTSMDC"), duration=0.3, extra=""):
    """The text of a sweep.toml (examples/sweep.toml's form)."""
    names = ", ".join(f'"{c}"' for c in controllers)
    return (f'\nbase = "offset"\ncontrollers = [{names}]\nsamples = {samples}\nseed = {seed}\n\n'
            f"[scenario]\nduration = {duration}\n" + PAYLOAD + extra)


def without_wall_time(rows):
    """Result rows without their wall time, the only column two runs of one config may differ in."""
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]
