"""The sweep's sampler: every distribution honours its parameters (moments within 5 standard
errors on a large draw, truncation bounds), units convert to SI, and sample i's draws depend
on (master seed, i) only."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from nwmr_cosim.core.errors import UserError
from nwmr_cosim.core.sampling import make_distribution, norm_cdf, norm_ppf, sample_rng, truncnorm_mean
from nwmr_cosim.montecarlo.sweep import config_from_dict, draw_sample

N = 20000


def _cfg(dists, seed=7):
    return config_from_dict({"base": "offset", "samples": N, "seed": seed, "distributions": dists})


@pytest.fixture(scope="module")
def draws():
    """N samples drawn the way a sweep draws them (one generator per sample index)."""
    cfg = _cfg([
        {"key": "plant.dm", "dist": "uniform", "low": 0.5, "high": 4.0, "unit": "kg"},
        {"key": "initial_offset.x", "dist": "normal", "mean": -10.0, "std": 3.0, "unit": "cm"},
        # asymmetric truncation around the mean
        {"key": "plant.c_v", "dist": "truncnormal", "mean": 0.02, "std": 0.03, "low": 0.0,
         "high": 0.05, "unit": "N.m.s/rad"},
        # an upper-tail interval (a > 0): the mirrored branch of the inverse CDF
        {"key": "plant.c_c", "dist": "truncnormal", "mean": 0.0, "std": 0.01, "low": 0.02,
         "high": 0.04, "unit": "N.m"},
        {"key": "plant.dI", "dist": "choice", "values": [0.0, 0.01, 0.05], "weights": [1, 2, 1],
         "unit": "kg.m2"},
    ])
    rows = [draw_sample(cfg, i) for i in range(N)]
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def _close(est, expected, se, what):
    assert abs(est - expected) < 5 * se, f"{what}: {est} vs {expected} (5 SE = {5 * se})"


def _truncnorm_moments(mu, sd, lo, hi):
    """Mean and variance of the truncated normal, written out independently of sampling.py."""
    phi = lambda z: math.exp(-z * z / 2) / math.sqrt(2 * math.pi)
    Phi = lambda z: 0.5 * (1 + math.erf(z / math.sqrt(2)))
    a, b = (lo - mu) / sd, (hi - mu) / sd
    Z = Phi(b) - Phi(a)
    mean = mu + sd * (phi(a) - phi(b)) / Z
    var = sd ** 2 * (1 + (a * phi(a) - b * phi(b)) / Z - ((phi(a) - phi(b)) / Z) ** 2)
    return mean, var


@pytest.mark.slow
def test_uniform(draws):
    x = draws["plant.dm"]
    lo, hi = 0.5, 4.0
    assert x.min() >= lo and x.max() < hi
    var = (hi - lo) ** 2 / 12
    _close(x.mean(), (lo + hi) / 2, math.sqrt(var / N), "uniform mean")
    mu4 = (hi - lo) ** 4 / 80
    _close(x.var(ddof=1), var, math.sqrt((mu4 - var ** 2) / N), "uniform variance")


@pytest.mark.slow
def test_normal_converted_to_si(draws):
    x = draws["initial_offset.x"]                 # drawn in cm, stored in m
    mu, sd = -0.10, 0.03
    _close(x.mean(), mu, sd / math.sqrt(N), "normal mean")
    _close(x.var(ddof=1), sd ** 2, sd ** 2 * math.sqrt(2 / N), "normal variance")
    skew = np.mean(((x - x.mean()) / x.std()) ** 3)
    _close(skew, 0.0, math.sqrt(6 / N), "normal skewness")


@pytest.mark.slow
@pytest.mark.parametrize("key,mu,sd,lo,hi", [("plant.c_v", 0.02, 0.03, 0.0, 0.05),
                                             ("plant.c_c", 0.0, 0.01, 0.02, 0.04)])
def test_truncnormal(draws, key, mu, sd, lo, hi):
    x = draws[key]
    assert x.min() >= lo and x.max() <= hi
    mean, var = _truncnorm_moments(mu, sd, lo, hi)
    assert truncnorm_mean(mu, sd, lo, hi) == pytest.approx(mean, rel=1e-9, abs=1e-15)
    _close(x.mean(), mean, math.sqrt(var / N), f"{key} truncated-normal mean")
    # the variance estimate's SE from the sample's own fourth moment
    m4 = np.mean((x - x.mean()) ** 4)
    _close(x.var(ddof=1), var, math.sqrt((m4 - var ** 2) / N), f"{key} truncated-normal variance")
    # it is not just the untruncated normal clipped: no mass piles up on the bounds
    assert np.mean(x == lo) < 1e-3 and np.mean(x == hi) < 1e-3


@pytest.mark.slow
def test_choice(draws):
    x = draws["plant.dI"]
    p = {0.0: 0.25, 0.01: 0.5, 0.05: 0.25}
    assert set(np.unique(x)) <= set(p)
    for v, pv in p.items():
        _close(np.mean(x == v), pv, math.sqrt(pv * (1 - pv) / N), f"choice frequency of {v}")


def test_draws_depend_on_seed_and_index_only():
    d = [{"key": "plant.dm", "dist": "uniform", "low": 0.0, "high": 1.0, "unit": "kg"},
         {"key": "initial_offset.phi", "dist": "normal", "mean": 0.0, "std": 5.0, "unit": "deg"}]
    cfg = _cfg(d, seed=123)
    forward = [draw_sample(cfg, i) for i in range(50)]
    backward = [draw_sample(cfg, i) for i in reversed(range(50))][::-1]
    assert forward == backward
    assert draw_sample(cfg, 3) == draw_sample(_cfg(d, seed=123), 3)
    assert draw_sample(cfg, 3) != draw_sample(cfg, 4)
    assert draw_sample(cfg, 3) != draw_sample(_cfg(d, seed=124), 3)
    # the documented derivation
    rng = np.random.default_rng(np.random.SeedSequence([123, 3]))
    assert draw_sample(cfg, 3)["plant.dm"] == rng.uniform(0.0, 1.0)
    assert draw_sample(cfg, 3)["initial_offset.phi"] == pytest.approx(
        5.0 * rng.standard_normal() * math.pi / 180, rel=1e-15)


def test_norm_ppf_inverts_cdf():
    for p in [1e-300, 1e-12, 1e-6, 0.01, 0.02425, 0.3, 0.5, 0.77, 0.99, 1 - 1e-9]:
        z = norm_ppf(p)
        assert norm_cdf(z) == pytest.approx(p, rel=1e-9)
    assert norm_ppf(0.5) == pytest.approx(0.0, abs=1e-15)
    assert norm_ppf(0.975) == pytest.approx(1.959963984540054, rel=1e-12)


@pytest.mark.parametrize("table,needle", [
    ({"dist": "gauss", "mean": 0, "std": 1, "unit": "kg"}, "dist = 'gauss'"),
    ({"dist": "normal", "mean": 0, "std": 0, "unit": "kg"}, "std = 0"),
    ({"dist": "normal", "mean": 0, "unit": "kg"}, "std is missing"),
    ({"dist": "uniform", "low": 2, "high": 1, "unit": "kg"}, "high = 1"),
    ({"dist": "truncnormal", "mean": 0, "std": 1, "low": 1, "high": 1, "unit": "kg"}, "high = 1"),
    ({"dist": "choice", "values": [], "unit": "kg"}, "values = []"),
    ({"dist": "choice", "values": [1, 2], "weights": [1], "unit": "kg"}, "weights"),
    ({"dist": "choice", "values": [1, 2], "weights": [-1, 2], "unit": "kg"}, "weights"),
    ({"dist": "uniform", "low": 0, "high": 1}, "unit is missing"),
    ({"dist": "uniform", "low": 0, "high": 1, "unit": "m"}, "unit = 'm'"),
    ({"dist": "uniform", "low": 0, "high": 1, "unit": "kg", "sigma": 3}, "sigma"),
    ({"dist": "normal", "mean": "a", "std": 1, "unit": "kg"}, "mean = 'a'"),
])
def test_bad_distribution_names_key(table, needle):
    with pytest.raises(UserError) as e:
        make_distribution(table, where="distributions[3].", si_unit="kg")
    msg = str(e.value)
    assert needle in msg and "distributions[3]." in msg, msg


def test_units_convert():
    d = make_distribution({"dist": "uniform", "low": 0, "high": 1, "unit": "g"}, si_unit="kg")
    assert d.to_si(500.0) == pytest.approx(0.5)
    d = make_distribution({"dist": "uniform", "low": 0, "high": 1, "unit": "deg"}, si_unit="rad")
    assert d.to_si(180.0) == pytest.approx(math.pi)
    assert sample_rng(1, 2).random() == np.random.default_rng(np.random.SeedSequence([1, 2])).random()


# -- parameters whose arithmetic overflows (issue 21, item 3) -----------------------------------
# Each parameter is finite on its own; what the sampler computes from them (the spread, the
# standardised bounds, a draw, its SI value, the weights' sum) is not. Before the check these
# raised OverflowError in numpy (uniform), drew inf (normal), or failed in every sample.
BIG = 1.7e308


@pytest.mark.parametrize("table,si,needle", [
    ({"dist": "uniform", "low": -BIG, "high": BIG, "unit": "kg"}, "kg", "high - low"),
    ({"dist": "uniform", "low": 1e308, "high": 1.5e308, "unit": "km"}, "m", "in m"),
    ({"dist": "normal", "mean": 0.0, "std": 1e307, "unit": "kg"}, "kg", "mean +- 40 std"),
    ({"dist": "normal", "mean": BIG, "std": 1e306, "unit": "kg"}, "kg", "mean +- 40 std"),
    ({"dist": "normal", "mean": 1e307, "std": 1.0, "unit": "km"}, "m", "mean +- 40 std"),
    ({"dist": "truncnormal", "mean": 1e308, "std": 1.0, "low": -BIG, "high": BIG, "unit": "kg"},
     "kg", "(low - mean) / std"),
    ({"dist": "truncnormal", "mean": 0.0, "std": 5e-324, "low": -1.0, "high": 1.0, "unit": "kg"},
     "kg", "(low - mean) / std"),
    ({"dist": "truncnormal", "mean": 0.0, "std": 1.0, "low": -1e308, "high": 1e308, "unit": "km"},
     "m", "in m"),
    ({"dist": "choice", "values": [1.0, 1e308], "unit": "km"}, "m", "values[1]"),
    ({"dist": "choice", "values": [1, 10 ** 400], "unit": "kg"}, "kg", "values[1]"),
    ({"dist": "choice", "values": [1, 2], "weights": [BIG, BIG], "unit": "kg"}, "kg",
     "sum of weights"),
    ({"dist": "uniform", "low": 0, "high": 10 ** 400, "unit": "kg"}, "kg", "high = 1000"),
    ({"dist": "normal", "mean": 0, "std": 10 ** 400, "unit": "kg"}, "kg", "std = 1000"),
])
def test_parameters_whose_arithmetic_overflows_are_refused(table, si, needle):
    with pytest.raises(UserError) as e:
        make_distribution(table, where="distributions[0].", si_unit=si)
    msg = str(e.value)
    assert needle in msg and "distributions[0]." in msg and "\n" not in msg, msg


def test_large_but_representable_parameters_draw_finite_values():
    # the edge of what is accepted: every draw and its mean stay finite
    for t in ({"dist": "uniform", "low": -8e307, "high": 8e307, "unit": "kg"},
              {"dist": "uniform", "low": 1e308, "high": 1.7e308, "unit": "kg"},
              {"dist": "normal", "mean": 0.0, "std": 1e306, "unit": "kg"},
              {"dist": "truncnormal", "mean": 0.0, "std": 1e300, "low": -1e307, "high": 1e307,
               "unit": "kg"}):
        d = make_distribution(t, si_unit="kg")
        xs = [d.draw(sample_rng(3, i)) for i in range(200)]
        assert all(math.isfinite(x) for x in xs) and math.isfinite(d.mean()), t
    d = make_distribution({"dist": "uniform", "low": 1.0, "high": 3.0, "unit": "kg"}, si_unit="kg")
    assert d.mean() == 2.0


def test_sweep_with_overflowing_uniform_is_one_line_exit_2(tmp_path):
    cfg = tmp_path / "ov.toml"
    cfg.write_text('base = "offset"\ncontrollers = ["CKC"]\nsamples = 2\nseed = 1\n'
                   '[[distributions]]\nkey = "plant.dm"\ndist = "uniform"\n'
                   'low = -1.7e308\nhigh = 1.7e308\nunit = "kg"\n')
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "PYTHONPATH": root}
    for workers in ("0", "1"):
        out = tmp_path / f"o{workers}"
        p = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "sweep", str(cfg), "-o",
                            str(out), "--workers", workers], capture_output=True, text=True,
                           timeout=300, env=env, check=False)
        assert p.returncode == 2, p.stderr
        assert p.stderr.count("\n") == 1 and "high - low" in p.stderr, p.stderr
        assert not out.exists()
