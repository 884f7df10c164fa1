"""The solid of revolution's vectorised pieces against plain references (issue 21): per-slice
areas (hence radii) of a hand-built ellipse mask, the rectifying rotation, the median and the
mask's box."""

from __future__ import annotations

import numpy as np
import pytest

from lab.weight.revolution import _slices, fast_median, mask_box, rectifying_rotation


def _overlap(a0, a1, b0, b1):
    return max(0.0, min(a1, b1) - max(a0, b0))


def _slices_reference(st, w, half, half_n, lo, hi, step):
    """Pixel by pixel, slice by slice: each pixel's footprint [s - half, s + half] x [t - half_n, t + half_n]
    split by interval overlaps between the slices and between the two sides of the axis (t < 0: left)."""
    n = max(int(np.ceil((hi - lo) / step)), 1)
    left, right = np.zeros(n), np.zeros(n)
    for (s, t), wi in zip(st.tolist(), w.tolist()):
        fl = _overlap(t - half_n, t + half_n, -np.inf, 0.0) / (2 * half_n)
        for i in range(n):
            a = _overlap(s - half, s + half, lo + i * step, lo + (i + 1) * step) / (2 * half)
            left[i] += wi * a * fl
            right[i] += wi * a * (1.0 - fl)
    return left / step, right / step


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 90.0])
def test_slices_match_a_plain_reference_on_an_ellipse(angle_deg):
    # an ellipse of semi-axes 14 x 6 px, centre off the pixel grid, its long axis at angle_deg
    a_px, b_px, cu, cv = 14.0, 6.0, 20.3, 18.6
    th = np.radians(angle_deg)
    d = np.array([np.cos(th), np.sin(th)])
    nrm = np.array([-d[1], d[0]])
    v, u = np.mgrid[0:40, 0:40]
    rel = np.stack([u - cu, v - cv], axis=-1).astype(float)
    s_all, t_all = rel @ d, rel @ nrm
    mask = (s_all / a_px) ** 2 + (t_all / b_px) ** 2 <= 1.0
    st = np.column_stack([s_all[mask], t_all[mask]])
    w = np.ones(len(st))  # pixel areas (px^2)
    half = half_n = 0.5 * (abs(d[0]) + abs(d[1]))
    step = 1.5
    assert 2 * half <= step
    lo, hi = -a_px - 3.0, a_px + 3.0
    edges, left, right, k = _slices(st, w, half, half_n, lo, hi, step)
    ref_l, ref_r = _slices_reference(st, w, half, half_n, lo, hi, step)
    np.testing.assert_allclose(left, ref_l, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(right, ref_r, rtol=1e-12, atol=1e-12)
    # the radius per slice (the wider side) as radius "max" uses it
    np.testing.assert_allclose(np.maximum(left, right), np.maximum(ref_l, ref_r), rtol=1e-12, atol=1e-12)
    # area is conserved, and the radii follow the ellipse's half-width (a pixel's worth of raster error)
    assert (left + right).sum() * step == pytest.approx(mask.sum(), rel=1e-12)
    sc = 0.5 * (edges[:-1] + edges[1:])
    inner = np.abs(sc) < 0.8 * a_px
    true_half = b_px * np.sqrt(1.0 - (sc[inner] / a_px) ** 2)
    assert np.abs(0.5 * (left + right)[inner] - true_half).max() < 1.0
    assert len(edges) == len(left) + 1 and k.shape == (len(st),)
    ks = np.floor((st[:, 0] - lo) / step).astype(int)
    assert np.array_equal(k, np.where((ks >= 0) & (ks < len(left)), ks, -1))


def _rodrigues(ray):
    d = np.asarray(ray, float) / np.linalg.norm(ray)
    ax = np.array([d[1], -d[0], 0.0])
    s, c = np.linalg.norm(ax), d[2]
    if s < 1e-12:
        return np.eye(3)
    kx, ky, kz = ax / s
    K = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def test_rectifying_rotation_is_rodrigues():
    rng = np.random.default_rng(21)
    rays = np.column_stack([rng.normal(0, 0.5, 200), rng.normal(0, 0.5, 200), rng.uniform(0.3, 1.5, 200)])
    for ray in list(rays) + [np.array([0.0, 0.0, 1.0]), np.array([1e-14, 0.0, 1.0])]:
        R = rectifying_rotation(ray)
        np.testing.assert_allclose(R, _rodrigues(ray), rtol=0, atol=1e-14)
        np.testing.assert_allclose(R @ (ray / np.linalg.norm(ray)), [0.0, 0.0, 1.0], atol=1e-14)


def test_fast_median_equals_numpy():
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 8, 9, 100, 101, 1000):
        x = np.round(rng.normal(0.4, 0.01, n), 3)  # quantised, with ties (as depths in mm)
        assert fast_median(x) == np.median(x)
    assert np.isnan(fast_median(np.array([1.0, np.nan, 2.0])))


def test_mask_box_any_memory_order():
    m = np.zeros((30, 40), bool)
    m[3:9, 12:31] = True
    m[20, 5] = True
    expect = (5, 3, 26, 18)
    assert mask_box(m) == expect
    assert mask_box(np.asfortranarray(m)) == expect
    wide = np.zeros((30, 80), bool)
    wide[:, ::2] = m
    assert mask_box(wide[:, ::2]) == expect  # neither C- nor Fortran-contiguous: a copy
    assert mask_box(np.zeros((4, 5), bool)) == (0, 0, 0, 0)


@pytest.mark.parametrize("px", [-2, -1, 1, 2])
def test_perturb_mask_on_the_box_equals_the_whole_image(px):
    import cv2

    from lab.weight.revolution import perturb_mask

    rng = np.random.default_rng(px + 10)
    k = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    op = cv2.dilate if px > 0 else cv2.erode
    for y, x in [(0, 0), (10, 20), (35, 55)]:  # at the image's corner, inside, at the far corner
        m = np.zeros((48, 64), bool)
        m[y : y + 13, x : x + 9] = rng.random(m[y : y + 13, x : x + 9].shape) < 0.85
        ref = op(m.astype(np.uint8), k, iterations=abs(px), borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
        assert np.array_equal(perturb_mask(np.asfortranarray(m), px), ref)
