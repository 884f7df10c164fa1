"""Small vector geometry shared by the stages: unit vectors and the principal (PCA) axis.

The one PCA-axis rule of the lab: the axis of largest variance, its sign chosen so that it
points along ``towards`` (default +y, "down" in the camera frame and in images: a hanging
berry's top -> bottom direction); an axis perpendicular to ``towards`` points along +x.
"""

from __future__ import annotations

import numpy as np

__all__ = ["unit", "principal_components", "principal_axis"]

_TIE = 1e-12


def unit(v) -> np.ndarray:
    """``v / |v|``; NaN of the same shape for a zero vector.

    >>> unit([3.0, 4.0]).tolist()
    [0.6, 0.8]
    """
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.full_like(v, np.nan)


def principal_components(points) -> tuple[np.ndarray, np.ndarray]:
    """The PCA of a point set: (variances (D,) ascending, axes (D, D), column i the axis of
    variance i), from the sample covariance (N - 1); the axes' signs are LAPACK's.

    points : (N, D) array of finite values (see :func:`principal_axis` for NaN rows and the sign).

    >>> w, v = principal_components(np.array([[0.0, 0.0], [0.0, 2.0], [0.0, 4.0]]))
    >>> w.round(6).tolist(), np.abs(v[:, -1]).tolist()
    ([0.0, 4.0], [0.0, 1.0])
    """
    pts = np.asarray(points, dtype=float)
    c = pts - pts.mean(axis=0)
    return np.linalg.eigh(c.T @ c / max(len(pts) - 1, 1))


def principal_axis(points, *, towards=None) -> tuple[np.ndarray, float]:
    """Principal axis of a point set.

    points : (N, D) array, D = 2 (pixels) or 3 (metres); rows with NaN are dropped.
    Returns (axis (D,) unit vector, standard deviation along it in the unit of ``points``).
    The sign makes ``axis @ towards >= 0`` (default ``towards`` = +y); on a tie, +x.

    >>> a, sd = principal_axis(np.array([[0.0, 0.0], [0.0, 2.0], [0.0, 4.0]]))
    >>> a.tolist(), round(sd, 6)
    ([0.0, 1.0], 2.0)
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2:
        raise ValueError(f"points must be (N, D), got shape {pts.shape}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 2:
        raise ValueError(f"need at least 2 points for a principal axis, got {len(pts)}")
    w, v = principal_components(pts)
    d = v[:, -1]
    ref = np.eye(pts.shape[1])[1] if towards is None else np.asarray(towards, dtype=float)
    s = float(d @ ref)
    if s < -_TIE or (abs(s) <= _TIE and d[0] < 0):
        d = -d
    return d, float(np.sqrt(max(w[-1], 0.0)))
