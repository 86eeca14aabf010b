"""Closed forms of the torque-free rigid body, for validation (L_o = 0, I constant).

Principal frame, I1 < I2 < I3 (kg m^2). Landau & Lifshitz section 37: Pi(t) by Jacobi
elliptic functions, the period, and Montgomery's phase theta = 2 E T / |L| - Lambda
(Lambda: solid angle enclosed by Pi/|L|, by adaptive quadrature of the closed-form curve,
independent of satphase's integrator).

scipy (``special``, ``integrate``) is imported by the closed forms that use it, not by the
module: the estimator's loop check imports :func:`rigid_body_period` (plain floats) on the
start-up path of the replay and the nodes, which loads no scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from satphase.core import rules
from satphase.core.rotation import wrap_angle
from satphase.core.types import Vector3

__all__ = ['RigidBodyOrbit', 'complete_elliptic_k', 'rigid_body_period']


@dataclass(frozen=True)
class RigidBodyOrbit:
    """The orbit of Pi for principal moments ``moments`` (ascending) and Pi(0)."""

    moments: tuple[float, float, float]
    initial_momentum: Vector3

    def __post_init__(self) -> None:
        i1, i2, i3 = self.moments
        if not (0 < i1 < i2 < i3):
            raise ValueError('closed form needs 0 < I1 < I2 < I3')

    @property
    def momentum_norm(self) -> float:
        """|L| = |Pi| (kg m^2/s)."""
        return math.sqrt(sum(c * c for c in self.initial_momentum))

    @property
    def energy(self) -> float:
        """E = 1/2 Pi . I^-1 Pi (J)."""
        return 0.5 * sum(p * p / i for p, i in zip(self.initial_momentum, self.moments))

    def _about_axis_3(self) -> bool:
        return self.momentum_norm ** 2 > 2.0 * self.energy * self.moments[1]

    def _parameters(self) -> tuple[float, float, tuple[float, float, float], tuple[int, int, int]]:
        """(k^2, frequency nu, amplitudes, axis order) in L&L's notation, axes permuted
        so that the 'dn' axis is the one circled."""
        i1, i2, i3 = self.moments
        m2 = self.momentum_norm ** 2
        e = self.energy
        if self._about_axis_3():
            a, b, c = i1, i2, i3
            order = (0, 1, 2)
        else:
            a, b, c = i3, i2, i1
            order = (2, 1, 0)
        k2 = (b - a) * (2 * e * c - m2) / ((c - b) * (m2 - 2 * e * a))
        nu = math.sqrt((c - b) * (m2 - 2 * e * a) / (a * b * c))
        amp = (math.sqrt((2 * e * c - m2) / (a * (c - a))) * a,
               math.sqrt((2 * e * c - m2) / (b * (c - b))) * b,
               math.sqrt((m2 - 2 * e * a) / (c * (c - a))) * c)
        return k2, nu, amp, order

    @property
    def period(self) -> float:
        """Period T of Pi(t) (s): 4 K(k) / nu."""
        from scipy import special

        k2, nu, _, _ = self._parameters()
        period: float = 4.0 * special.ellipk(k2) / nu   # a numpy float64 (a float subclass)
        return period

    def momentum(self, t: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Pi(t), shape (..., 3), kg m^2/s, matching Pi(0) and Euler's equations."""
        from scipy import special

        k2, nu, amp, order = self._parameters()
        p0 = [self.initial_momentum[i] for i in order]
        i_perm = [self.moments[i] for i in order]
        # Phase tau0 from (cn, sn) of the first two permuted components.
        cn0 = p0[0] / amp[0] if amp[0] > 0 else 1.0
        sn0 = p0[1] / amp[1] if amp[1] > 0 else 0.0
        phi0 = math.atan2(sn0, cn0)
        tau0 = special.ellipkinc(phi0, k2) if abs(phi0) <= math.pi / 2 else (
            math.copysign(2 * special.ellipk(k2), phi0) - special.ellipkinc(
                math.copysign(math.pi, phi0) - phi0, k2))
        s3 = 1.0 if p0[2] >= 0 else -1.0
        # Euler: d(Pi_b)/dt = (1/I_a - 1/I_c) Pi_c Pi_a ... sign of the sweep direction.
        a, b, c = i_perm
        direction = 1.0 if (1.0 / a - 1.0 / c) * s3 * (1.0 if order == (0, 1, 2) else -1.0) > 0 \
            else -1.0
        tau = tau0 + direction * nu * np.asarray(t, dtype=float)
        sn, cn, dn, _ = special.ellipj(tau, k2)
        permuted = np.stack([amp[0] * cn, amp[1] * sn, s3 * amp[2] * dn], axis=-1)
        out = np.empty_like(permuted)
        for k, axis in enumerate(order):
            out[..., axis] = permuted[..., k]
        return out

    def solid_angle(self) -> float:
        """Lambda: signed solid angle (sr) enclosed by Pi/|L| over one period, by quadrature."""
        from scipy import integrate

        norm = self.momentum_norm
        k2, nu, amp, order = self._parameters()
        axis = np.zeros(3)
        axis[order[2]] = 1.0 if self.initial_momentum[order[2]] >= 0 else -1.0
        moments = np.array(self.moments)

        def integrand(t: float) -> float:
            pi = self.momentum(t)
            p = pi / norm
            dp = np.cross(pi, pi / moments) / norm
            return float(axis @ np.cross(p, dp) / (1.0 + axis @ p))

        value: float
        value, _ = integrate.quad(integrand, 0.0, self.period, epsabs=1e-13, epsrel=1e-13,
                                  limit=500)
        return value

    def montgomery_phase(self) -> float:
        """theta = 2 E T / |L| - Lambda, wrapped to (-pi, pi] (Montgomery 1991)."""
        dynamic = 2.0 * self.energy * self.period / self.momentum_norm
        return wrap_angle(dynamic - self.solid_angle())


def complete_elliptic_k(m: float) -> float:
    """K(m) = int_0^{pi/2} (1 - m sin^2 x)^(-1/2) dx for 0 <= m < 1 (inf at m >= 1), by the
    arithmetic-geometric mean (rules.complete_elliptic_k; the run-time watchdog calls it
    once per sample); agrees with scipy.special.ellipk to round-off."""
    return rules.complete_elliptic_k(m)


def rigid_body_period(moments: tuple[float, float, float], norm2: float,
                      energy: float) -> float:
    """Period (s) of Pi of the rigid body with principal moments ``moments`` (ascending,
    I1 <= I2 <= I3, kg m^2), |L|^2 = ``norm2`` and energy E = ``energy`` (J).

    Landau & Lifshitz section 37 (docs/physics.md), any side of the separatrix; math.inf on it
    (the homoclinic orbit never returns) and where Pi is one of a continuum of equilibria
    (two equal moments). Plain floats (rules.rigid_body_period); :class:`RigidBodyOrbit` is
    the independent reference.
    """
    return rules.rigid_body_period(moments, norm2, energy)
