"""The sensor model between the plant's outputs and the controller: a stage of the closed loop
(``loop.LoopEngine``).

Per communication point n it turns the true plant outputs into a measurement
(x, y, phi, v, omega):

* encoder odometry (``encoder_cpr`` > 0): the wheel angles theta_R, theta_L are quantised to
  2 pi / cpr (floor), v and omega come from the quantised increments over one step
  (v = r (dR + dL) / (2 h), omega = r (dR - dL) / (2 b h)) and the posture is dead-reckoned
  with the midpoint heading; the first sample takes the true posture and velocity;
* white Gaussian noise (std per channel, one ``numpy.random.default_rng(seed)`` draw of
  (N + 1) x 5 normals, so a run is reproducible from its seed);
* a measurement delay of ``delay_steps`` samples (the first samples repeat sample 0).

The paper's experiments use none of these (exact measurements); they serve the robustness
sweeps. A stage is a callable ``stage(n, Yv, i, x, y, phi, v, omega) -> (mx, my, mphi, mv,
momega)`` (Yv: the output recorder as a flat memoryview, i: the row's offset in it) called at
every communication point n = 0..N, the last one for the record only.

Examples
--------
>>> from nwmr_cosim.sim.sensors import sensor_active
>>> sensor_active(None)                # no sensor model: the loop feeds exact outputs
False
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SensorModel", "sensor_active"]


def sensor_active(sensor):
    """True if the spec (scenario.scenario.SensorSpec or None) changes what the controller sees."""
    return bool(getattr(sensor, "noise_pos", 0) or getattr(sensor, "noise_phi", 0)
                or getattr(sensor, "noise_v", 0) or getattr(sensor, "noise_omega", 0)
                or getattr(sensor, "encoder_cpr", 0) or getattr(sensor, "delay_steps", 0))


class SensorModel:
    """Noise, encoder odometry and delay on the plant outputs (a loop stage).

    Parameters
    ----------
    spec : scenario.scenario.SensorSpec
        noise_pos (m), noise_phi (rad), noise_v (m/s), noise_omega (rad/s), seed, encoder_cpr
        (counts per wheel revolution), delay_steps.
    n_steps : int
        N; noise is drawn for the N + 1 communication points.
    step : float
        communication step h (s).
    wheel_radius, half_track : float
        r and b of the plant (m), for the odometry.
    encoder_index : (int, int) or None
        columns of theta_R, theta_L in the output recorder (needed when encoder_cpr > 0).
    """

    def __init__(self, spec, n_steps, step, wheel_radius=0.042, half_track=0.186,
                 encoder_index=None):
        std = np.array([spec.noise_pos, spec.noise_pos, spec.noise_phi, spec.noise_v,
                        spec.noise_omega], dtype=float)
        self.noise = None
        if np.any(std > 0):
            rng = np.random.default_rng(spec.seed)
            self.noise = (rng.standard_normal((n_steps + 1, 5)) * std).tolist()
        self.cpr = int(spec.encoder_cpr or 0)
        self.delay = int(spec.delay_steps or 0)
        self.h = float(step)
        self.n_steps = n_steps
        if self.cpr:
            self.q = 2.0 * math.pi / self.cpr
            self.r = float(wheel_radius)
            self.b = float(half_track)
            self.itR, self.itL = encoder_index
        self.meas = []          # per-sample measurement tuples (x, y, phi, v, omega)
        self._est = None
        self._prev = None

    def __call__(self, n, Yv, i, x, y, ph, v, w):
        """Record the measurement of sample n; return what the controller sees at n."""
        if self.cpr:
            q, h = self.q, self.h
            qR = q * math.floor(Yv[i + self.itR] / q)
            qL = q * math.floor(Yv[i + self.itL] / q)
            est = self._est
            if est is None:
                est = self._est = [x, y, ph]
                mv, mw = v, w
            else:
                qR_prev, qL_prev = self._prev
                r, b = self.r, self.b
                dR, dL = qR - qR_prev, qL - qL_prev
                mv = r * (dR + dL) / (2.0 * h)
                mw = r * (dR - dL) / (2.0 * b * h)
                a = est[2] + 0.5 * mw * h
                est[0] += mv * h * math.cos(a)
                est[1] += mv * h * math.sin(a)
                est[2] += mw * h
            self._prev = (qR, qL)
            mx, my, mp = est
        else:
            mx, my, mp, mv, mw = x, y, ph, v, w
        if self.noise is not None:
            e = self.noise[n]
            mx += e[0]; my += e[1]; mp += e[2]; mv += e[3]; mw += e[4]
        meas = self.meas
        meas.append((mx, my, mp, mv, mw))
        d = self.delay
        return meas[n - d] if n >= d else meas[0]

    def recorded(self):
        """(N + 1) x 5 array of the measurements (NaN after a run that ended early)."""
        M = np.full((self.n_steps + 1, 5), np.nan)
        if self.meas:
            M[:len(self.meas)] = self.meas
        return M
