"""The density ceiling: PCW of an oracle that knows every true volume but only the mean density."""

from __future__ import annotations

import numpy as np

from .config import DensityConfig

__all__ = ["oracle_pcw", "oracle_pcw_expected"]


def oracle_pcw(volume_cm3, density_g_cm3, *, mean_density: float, thresholds) -> dict[float, float]:
    """PCW of an oracle that knows each true volume and uses the mean density.

    PCW@tau = fraction of berries with |w_hat - w| <= tau * w, w_hat = V * mean_density.
    Returns {tau: fraction}.

    >>> oracle_pcw([10.0, 10.0], [1.0, 1.2], mean_density=1.0, thresholds=[0.05, 0.2])
    {0.05: 0.5, 0.2: 1.0}
    """
    rho = np.asarray(density_g_cm3, dtype=float)
    v = np.asarray(volume_cm3, dtype=float)
    err = np.abs(v * mean_density - v * rho) / (v * rho)
    return {float(t): float(np.mean(err <= t)) for t in thresholds}


def oracle_pcw_expected(density: DensityConfig, thresholds) -> dict[float, float]:
    """The same ceiling from the density distribution itself (truncated normal, exact).

    |mean/rho - 1| <= tau  <=>  mean/(1+tau) <= rho <= mean/(1-tau).

    >>> d = DensityConfig(mean=1.0, sd=0.05, min=0.8, max=1.2)
    >>> {t: round(p, 3) for t, p in oracle_pcw_expected(d, [0.3]).items()}
    {0.3: 1.0}
    """
    from scipy.stats import truncnorm

    mu, sd, lo, hi = density.mean, density.sd, density.min, density.max
    dist = truncnorm((lo - mu) / sd, (hi - mu) / sd, loc=mu, scale=sd)
    return {float(t): float(dist.cdf(mu / (1 - t)) - dist.cdf(mu / (1 + t))) for t in thresholds}
