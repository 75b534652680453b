"""Least-squares sphere, cylinder and plane fits against closed-form geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from depthfix.evaluator.metrology.fits import (
    arc_half_angle_deg,
    fit_cylinder,
    fit_plane,
    fit_sphere,
    form_range,
    orthonormal_basis,
)

EXACT_MM = 1e-8  # noise-free points: the fit is exact up to the optimiser's tolerance
EXACT_DEG = 1e-6


def _cap(rng, center, radius, half_angle_deg, n, axis=(0.0, 0.0, 1.0)):
    """Points uniformly on a spherical cap about ``axis``."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    e1, e2 = orthonormal_basis(a)
    cos_t = rng.uniform(math.cos(math.radians(half_angle_deg)), 1.0, n)
    phi = rng.uniform(0.0, 2 * math.pi, n)
    sin_t = np.sqrt(1 - cos_t**2)
    u = (np.outer(sin_t * np.cos(phi), e1) + np.outer(sin_t * np.sin(phi), e2) + np.outer(cos_t, a))
    return np.asarray(center, float) + radius * u


def _arc(rng, point, axis, radius, half_angle_deg, length, n):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    e1, e2 = orthonormal_basis(a)
    t = np.radians(rng.uniform(-half_angle_deg, half_angle_deg, n))
    s = rng.uniform(-length / 2, length / 2, n)
    return (np.asarray(point, float) + np.outer(s, a) + radius * (np.outer(np.cos(t), e2) + np.outer(np.sin(t), e1)))


def test_sphere_from_a_hemisphere_is_exact(rng):
    pts = _cap(rng, [3.0, -4.0, 20.0], 7.1, 85.0, 400)
    s = fit_sphere(pts)
    assert s.converged
    np.testing.assert_allclose(s.center_mm, [3.0, -4.0, 20.0], atol=EXACT_MM)
    np.testing.assert_allclose(s.radius_mm, 7.1, atol=EXACT_MM)
    np.testing.assert_allclose(s.residuals_mm, 0.0, atol=EXACT_MM)
    np.testing.assert_allclose(s.arc_half_angle_deg, 85.0, atol=1.0)


def test_sphere_with_noise_is_unbiased_and_its_standard_error_is_honest(rng):
    sigma, r = 0.05, 10.0
    radii = []
    ses = []
    for _ in range(60):
        pts = _cap(rng, [0.0, 0.0, 0.0], r, 70.0, 300)
        pts += rng.normal(0.0, sigma, pts.shape) / math.sqrt(3)  # isotropic, sigma along the normal
        s = fit_sphere(pts)
        radii.append(s.radius_mm)
        ses.append(s.radius_se_mm)
    radii = np.array(radii)
    np.testing.assert_allclose(radii.mean(), r, atol=3 * radii.std() / math.sqrt(len(radii)))
    np.testing.assert_allclose(np.mean(ses), radii.std(), rtol=0.3)  # the reported SE matches the scatter


def test_small_caps_are_measured_as_small(rng):
    pts = _cap(rng, [0.0, 0.0, 0.0], 5.0, 10.0, 500, axis=[0.3, 0.1, 1.0])
    s = fit_sphere(pts)
    np.testing.assert_allclose(s.arc_half_angle_deg, 10.0, atol=0.3)
    np.testing.assert_allclose(arc_half_angle_deg(pts), 10.0, atol=0.3)  # radial directions from the centre


def test_cylinder_with_a_tilted_axis_is_exact(rng):
    axis = np.array([0.2, 1.0, -0.1])
    axis /= np.linalg.norm(axis)
    pts = _arc(rng, [5.0, 0.0, 12.0], axis, 3.0, 80.0, 60.0, 800)
    c = fit_cylinder(pts)
    assert c.converged
    np.testing.assert_allclose(c.radius_mm, 3.0, atol=EXACT_MM)
    np.testing.assert_allclose(abs(c.axis @ axis), 1.0, atol=1e-12)
    d = c.point_mm - [5.0, 0.0, 12.0]
    np.testing.assert_allclose(np.linalg.norm(d - (d @ axis) * axis), 0.0, atol=EXACT_MM)
    np.testing.assert_allclose(c.arc_half_angle_deg, 80.0, atol=1.0)
    np.testing.assert_allclose(c.residuals_mm, 0.0, atol=EXACT_MM)


def test_cylinder_from_a_start_and_a_narrow_arc(rng):
    pts = _arc(rng, [0.0, 0.0, 0.0], [0, 1, 0], 1.0, 15.0, 40.0, 300)
    c = fit_cylinder(pts, start=(np.array([0.0, 0.0, 0.05]), np.array([0.0, 1.0, 0.0]), 1.1))
    np.testing.assert_allclose(c.radius_mm, 1.0, atol=1e-6)
    np.testing.assert_allclose(c.arc_half_angle_deg, 15.0, atol=0.5)


def test_plane_normal_and_flatness(rng):
    n = np.array([math.sin(math.radians(46.0)), 0.0, math.cos(math.radians(46.0))])
    e1, e2 = orthonormal_basis(n)
    uv = rng.uniform(-20.0, 20.0, (2000, 2))
    pts = [1.0, 2.0, 9.0] + uv[:, :1] * e1 + uv[:, 1:] * e2
    f = fit_plane(pts, toward=[0, 0, 1])
    np.testing.assert_allclose(f.normal, n, atol=1e-12)
    np.testing.assert_allclose(math.degrees(math.atan2(f.normal[0], f.normal[2])), 46.0, atol=EXACT_DEG)
    np.testing.assert_allclose(f.flatness_mm, 0.0, atol=1e-9)
    # a 0.03 mm ridge across the middle of a symmetric grid: the normal stays, flatness is the ridge,
    # and with half the points raised the residuals are +-0.015
    g1, g2 = np.meshgrid(np.linspace(-20.0, 20.0, 41), np.linspace(-20.0, 20.0, 40))
    grid = np.column_stack((g1.ravel(), g2.ravel()))
    ridge = np.where(np.abs(grid[:, 1]) < 10.0, 0.03, 0.0)
    stepped = [1.0, 2.0, 9.0] + grid[:, :1] * e1 + grid[:, 1:] * e2 + ridge[:, None] * n
    g = fit_plane(stepped, toward=[0, 0, 1])
    np.testing.assert_allclose(g.normal, n, atol=1e-12)
    np.testing.assert_allclose(g.flatness_mm, 0.03, atol=1e-12)
    np.testing.assert_allclose(g.rms_mm, 0.015, atol=1e-12)


def test_form_range_excludes_the_worst_and_counts_them():
    r = np.zeros(2000)
    r[[5, 17, 900, 1999, 3, 4, 8]] = [9.0, -8.0, 7.0, -6.0, 5.0, 4.0, 3.0]
    keep, k = form_range(r, 0.003)
    assert k == 6  # floor(0.003 * 2000)
    assert not keep[[5, 17, 900, 1999, 3, 4]].any() and keep[8]
    assert form_range(np.zeros(300), 0.003)[1] == 0  # fewer than 334 points: none may go


@pytest.mark.parametrize("fraction", [0.003, 0.05, 0.5])
def test_form_range_breaks_ties_by_the_lowest_index(rng, fraction):
    """Oracle: the first k of a stable descending sort of |r|; residuals with many ties, and with NaN."""
    for trial in range(30):
        r = np.round(rng.normal(0.0, 1.0, int(rng.integers(1, 3000))), 1 if trial % 2 else 3)
        if trial % 7 == 0:
            r[rng.integers(0, len(r))] = np.nan
        keep, k = form_range(r, fraction)
        expected = np.ones(len(r), dtype=bool)
        expected[np.argsort(-np.abs(r), kind="stable")[:k]] = False
        np.testing.assert_array_equal(keep, expected)


def test_orthonormal_basis_is_right_handed(rng):
    for a in rng.normal(size=(20, 3)):
        a /= np.linalg.norm(a)
        e1, e2 = orthonormal_basis(a)
        np.testing.assert_allclose(np.array([e1, e2, a]) @ np.array([e1, e2, a]).T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(np.cross(e1, e2), a, atol=1e-12)


def test_bad_input_is_refused_with_the_reason():
    with pytest.raises(ValueError, match="at least 4 points"):
        fit_sphere(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="collinear"):
        fit_plane([[0, 0, 0], [1, 1, 1], [2, 2, 2]])
    with pytest.raises(ValueError, match="finite"):
        fit_cylinder(np.full((10, 3), np.nan))


# The fits against a naive oracle: scipy's Levenberg-Marquardt (MINPACK) with a central-difference
# Jacobian on the residual written directly (|(p - p0) x a| - r, |p - c| - r), tolerances at 1e-15.
ORACLE_MM = 1e-7  # the fast fit and the oracle reach the same least-squares minimum, to round-off
ORACLE_COST_REL = 1e-12  # the oracle, started at the fast fit, finds no lower cost


def _oracle_cylinder(pts, point, axis, radius):
    from scipy.optimize import least_squares

    a0 = np.asarray(axis, float) / np.linalg.norm(axis)
    e1, e2 = orthonormal_basis(a0)

    def geometry(x):
        a = a0 + x[0] * e1 + x[1] * e2
        return np.asarray(point, float) + x[2] * e1 + x[3] * e2, a / np.linalg.norm(a)

    def fun(x):
        p0, a = geometry(x)
        return np.linalg.norm(np.cross(pts - p0, a), axis=1) - x[4]

    res = least_squares(fun, np.array([0.0, 0.0, 0.0, 0.0, radius]), method="lm", jac="3-point",
                        ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=20000)
    p0, a = geometry(res.x)
    return p0, a, abs(res.x[4]), fun(res.x)


def _oracle_sphere(pts, center, radius):
    from scipy.optimize import least_squares

    def fun(x):
        return np.linalg.norm(pts - x[:3], axis=1) - x[3]

    res = least_squares(fun, np.r_[center, radius], method="lm", jac="3-point", ftol=1e-15, xtol=1e-15,
                        gtol=1e-15, max_nfev=20000)
    return res.x[:3], abs(res.x[3]), fun(res.x)


def _same_axis(p_a, a_a, p_b, a_b, atol_mm):
    np.testing.assert_allclose(abs(a_a @ a_b), 1.0, atol=atol_mm * 1e-3)
    d = p_b - p_a
    np.testing.assert_allclose(np.linalg.norm(d - (d @ a_a) * a_a), 0.0, atol=atol_mm)


@pytest.mark.parametrize(("radius", "half_angle", "sigma", "n"),
                         [(1.0, 70.0, 0.1, 380), (2.0, 80.0, 0.05, 760), (6.0, 60.0, 0.3, 2400),
                          (3.0, 20.0, 0.02, 900)])
def test_cylinder_is_the_oracles_least_squares_minimum(rng, radius, half_angle, sigma, n):
    axis = np.array([0.05, 1.0, -0.02])
    axis /= np.linalg.norm(axis)
    pts = _arc(rng, [4.0, 1.0, 9.0], axis, radius, half_angle, 40.0, n) + rng.normal(0.0, sigma, (n, 3))
    c = fit_cylinder(pts)
    assert c.converged
    # from the same start the oracle lands where the fit did
    start = (c.point_mm + np.array([0.02, 0.0, -0.03]), c.axis + np.array([0.002, 0.0, 0.001]), c.radius_mm * 1.01)
    p0, a, r, f = _oracle_cylinder(pts, *start)
    np.testing.assert_allclose(c.radius_mm, r, atol=ORACLE_MM)
    _same_axis(c.point_mm, c.axis, p0, a, ORACLE_MM)
    np.testing.assert_allclose(c.residuals_mm, np.abs(f) * np.sign(c.residuals_mm), atol=ORACLE_MM)
    # polished from the fit, the oracle finds nothing lower: the fit is a minimum, not a stop short of one
    _, _, _, g = _oracle_cylinder(pts, c.point_mm, c.axis, c.radius_mm)
    assert g @ g >= (c.residuals_mm @ c.residuals_mm) * (1 - ORACLE_COST_REL)


@pytest.mark.parametrize(("radius", "half_angle", "sigma", "n"),
                         [(5.0, 80.0, 0.3, 600), (10.0, 40.0, 0.05, 1500), (3.0, 25.0, 0.02, 400)])
def test_sphere_is_the_oracles_least_squares_minimum(rng, radius, half_angle, sigma, n):
    pts = _cap(rng, [2.0, -1.0, 30.0], radius, half_angle, n) + rng.normal(0.0, sigma, (n, 3))
    s = fit_sphere(pts)
    assert s.converged
    c, r, f = _oracle_sphere(pts, s.center_mm + np.array([0.05, -0.02, 0.1]), s.radius_mm * 1.02)
    np.testing.assert_allclose(s.radius_mm, r, atol=ORACLE_MM)
    np.testing.assert_allclose(s.center_mm, c, atol=ORACLE_MM)
    np.testing.assert_allclose(s.residuals_mm, f, atol=ORACLE_MM)


def test_a_thin_cylinder_in_noise_of_its_own_size_converges(rng):
    # 1 mm radius, 0.5 mm noise: scipy's LM with a finite-difference Jacobian ran out of its 200
    # evaluations here (the horizontal-cylinders capture under gaussian:0.5); Newton's steps converge
    pts = _arc(rng, [0.0, 0.0, 8.0], [1.0, 0.0, 0.0], 1.0, 75.0, 40.0, 380) + rng.normal(0.0, 0.5, (380, 3))
    c = fit_cylinder(pts)
    assert c.converged and c.evaluations < 50
    p0, a, r, _ = _oracle_cylinder(pts, c.point_mm, c.axis, c.radius_mm)
    np.testing.assert_allclose(c.radius_mm, r, atol=ORACLE_MM)
    _same_axis(c.point_mm, c.axis, p0, a, ORACLE_MM)


ROUNDOFF_MM = 1e-10  # points moved by 1e-13 of themselves move the fit by round-off only


def test_a_round_off_perturbation_changes_neither_the_fit_nor_its_evaluation_count(rng):
    # at the minimum a step's decrease is below the cost's round-off; the fit must not wander there
    # (result.json records measured.evaluations, and a pose changed in its last bits must give the same file)
    for radius, sigma in ((1.7, 0.3), (3.0, 0.05), (6.0, 0.5)):
        pts = _arc(rng, [-25.0, 0.0, 9.0], [0.0, 1.0, 0.0], radius, 80.0, 80.0, 800) + rng.normal(0.0, sigma, (800, 3))
        a = fit_cylinder(pts)
        for _ in range(5):
            b = fit_cylinder(pts * (1 + 1e-13 * rng.standard_normal(pts.shape)))
            assert b.evaluations == a.evaluations
            np.testing.assert_allclose(b.radius_mm, a.radius_mm, atol=ROUNDOFF_MM)
        pts = _cap(rng, [0.0, 0.0, 20.0], radius * 2, 60.0, 800) + rng.normal(0.0, sigma, (800, 3))
        s = fit_sphere(pts)
        for _ in range(5):
            t = fit_sphere(pts * (1 + 1e-13 * rng.standard_normal(pts.shape)))
            assert t.evaluations == s.evaluations
            np.testing.assert_allclose(t.radius_mm, s.radius_mm, atol=ROUNDOFF_MM)
