"""Closed-form distances against known answers and a brute-force surface sampling."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from depthfix.evaluator.references.analytic import Box, Sphere, solid_from_params

EXACT_MM = 1e-9
SAMPLED_MM = 0.08  # half the diagonal of the oracle's coarsest sample cell (1000 x 400 on a 16 mm ring), mm


def _frame(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q  # rows: a random orthonormal frame


def _check_closest(solid, points, signed):
    """The closest points lie on the surface, |signed| away from the points."""
    d, c = solid.query(points)
    np.testing.assert_allclose(d, signed, atol=EXACT_MM)
    np.testing.assert_allclose(np.linalg.norm(points - c, axis=1), np.abs(signed), atol=EXACT_MM)
    np.testing.assert_allclose(solid.signed(c), 0.0, atol=EXACT_MM)
    np.testing.assert_allclose(solid.signed(points), signed, atol=EXACT_MM)


def test_sphere_is_distance_to_centre_less_radius(rng):
    c, r = np.array([3.0, -2.0, 14.0]), 7.5
    s = Sphere("s", 1, c, r)
    p = c + rng.normal(size=(500, 3)) * 6
    _check_closest(s, p, np.linalg.norm(p - c, axis=1) - r)


def test_cylinder_side_caps_and_rims(rng):
    axes = _frame(rng)
    a, e1, e2 = axes
    c, r, length = np.array([1.0, 2.0, 12.0]), 3.0, 40.0
    cyl = solid_from_params("cylinder", "c", 1, {"center_mm": c, "axis": a, "radius_mm": r, "length_mm": length})
    n = 300
    phi = rng.uniform(0, 2 * np.pi, n)
    e = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    # beside the side, inside and out: distance = rho - r (closer than either cap)
    t = rng.uniform(-15, 15, n)
    rho = rng.uniform(r - 1.0, r + 4.0, n)
    _check_closest(cyl, c + t[:, None] * a + rho[:, None] * e, rho - r)
    # beyond a cap, within the radius: distance = |t| - L/2
    t = rng.choice([-1, 1], n) * rng.uniform(20.5, 30, n)
    rho = rng.uniform(0, r, n)
    _check_closest(cyl, c + t[:, None] * a + rho[:, None] * e, np.abs(t) - length / 2)
    # beyond the rim: distance to the circle
    dt, dr = rng.uniform(0.1, 5, n), rng.uniform(0.1, 5, n)
    p = c + (length / 2 + dt)[:, None] * a + (r + dr)[:, None] * e
    _check_closest(cyl, p, np.hypot(dt, dr))
    # inside near a cap: the cap is nearer than the side
    t = rng.uniform(19.0, 19.9, n)
    rho = rng.uniform(0, 1.5, n)
    _check_closest(cyl, c + t[:, None] * a + rho[:, None] * e, t - length / 2)


def test_box_and_plate(rng):
    axes = _frame(rng)
    half = np.array([5.0, 8.0, 1.5])
    c = np.array([0.0, 0.0, 10.0])
    box = solid_from_params("box", "b", 1, {"center_mm": c, "size_mm": 2 * half, "axes": axes})
    local = rng.uniform(-1, 1, (400, 3)) * (half + 3)
    gap = np.maximum(np.abs(local) - half, 0)
    inside = np.all(np.abs(local) <= half, axis=1)
    expected = np.where(inside, (np.abs(local) - half).max(axis=1), np.linalg.norm(gap, axis=1))
    _check_closest(box, c + local @ axes, expected)
    # a plate turned 30 deg about y: its front face is centred on center_mm, thickness behind it
    a = np.radians(30)
    n = np.array([np.sin(a), 0, np.cos(a)])
    plate = solid_from_params("plate", "p", 2, {"center_mm": [4.0, 1.0, 9.0], "normal": n, "size_mm": [10.0, 6.0],
                                                 "thickness_mm": 2.0, "angle_deg": 30.0})
    front = np.array([4.0, 1.0, 9.0]) + 0.7 * n
    np.testing.assert_allclose(plate.signed(front[None]), [0.7], atol=EXACT_MM)
    back = np.array([4.0, 1.0, 9.0]) - 2.0 * n - 0.4 * n
    np.testing.assert_allclose(plate.signed(back[None]), [0.4], atol=EXACT_MM)
    assert isinstance(plate, Box)
    np.testing.assert_allclose(plate.axes[1], [0, 1, 0], atol=EXACT_MM)  # size_mm[1] along y


def test_torus_and_cone(rng):
    a, e1, e2 = _frame(rng)
    c, big, small = np.array([2.0, -1.0, 15.0]), 9.0, 3.0
    torus = solid_from_params("torus", "t", 1, {"center_mm": c, "axis": a, "major_radius_mm": big,
                                                 "minor_radius_mm": small})
    n = 300
    phi, theta, s = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n), rng.uniform(0.2, 8.0, n)
    e = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    p = c + (big + s * np.cos(theta))[:, None] * e + (s * np.sin(theta))[:, None] * a
    _check_closest(torus, p, s - small)
    r1, r2, h = 9.0, 3.0, 12.0
    cone = solid_from_params("cone", "k", 2, {"base_center_mm": c, "axis": a, "radius1_mm": r1, "radius2_mm": r2,
                                               "height_mm": h})
    # off the middle of the slanted side, along its outward normal
    u = rng.uniform(0.3, 0.7, n)
    slant = np.array([h, r1 - r2]) / np.hypot(h, r1 - r2)  # (rho, t) outward normal of the side
    delta = rng.uniform(-0.5, 2.0, n)
    rho = r1 + (r2 - r1) * u + delta * slant[0]
    t = h * u + delta * slant[1]
    _check_closest(cone, c + t[:, None] * a + rho[:, None] * e, delta)
    # below the base disc
    drop = rng.uniform(0.1, 4.0, n)
    rho = rng.uniform(0.0, r1, n)
    _check_closest(cone, c - drop[:, None] * a + rho[:, None] * e, drop)


def _surface_samples(kind, params, count=1000, across=400):
    """Dense samples of each closed surface, from its own parametrisation (the brute-force oracle)."""
    g = np.linspace(0, 1, across)
    if kind == "sphere":
        c, r = np.asarray(params["center_mm"]), params["radius_mm"]
        u, v = np.meshgrid(np.linspace(0, 2 * np.pi, count), np.linspace(0, np.pi, count // 2))
        return c + r * np.column_stack([(np.cos(u) * np.sin(v)).ravel(), (np.sin(u) * np.sin(v)).ravel(),
                                        np.cos(v).ravel()])
    a = np.asarray(params["axis"], float)
    a /= np.linalg.norm(a)
    e1 = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    phi = np.linspace(0, 2 * np.pi, count)
    ring = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    if kind == "torus":
        c, big, small = np.asarray(params["center_mm"]), params["major_radius_mm"], params["minor_radius_mm"]
        th = np.linspace(0, 2 * np.pi, across)
        return (c + (big + small * np.cos(th))[None, :, None] * ring[:, None, :]
                + (small * np.sin(th))[None, :, None] * a).reshape(-1, 3)
    base = np.asarray(params["base_center_mm"])
    r1, r2, h = params["radius1_mm"], params["radius2_mm"], params["height_mm"]
    profile = [(r1 * g, 0 * g), (r1 + (r2 - r1) * g, h * g), (r2 * g, h + 0 * g)]  # base, side, top
    out = [base + t[None, :, None] * a + rho[None, :, None] * ring[:, None, :] for rho, t in profile]
    return np.concatenate([o.reshape(-1, 3) for o in out])


@pytest.mark.parametrize("kind,params", [
    ("sphere", {"center_mm": [1.0, 2.0, 3.0], "radius_mm": 6.0}),
    ("torus", {"center_mm": [0.0, 0.0, 10.0], "axis": [0.3, 0.1, 1.0], "major_radius_mm": 9.0,
               "minor_radius_mm": 3.0}),
    ("cone", {"base_center_mm": [0.0, 1.0, 9.0], "axis": [0.0, 0.2, 1.0], "radius1_mm": 9.0, "radius2_mm": 3.0,
              "height_mm": 12.0}),
])
def test_no_surface_sample_is_nearer_than_the_closed_form(kind, params, rng):
    solid = solid_from_params(kind, kind, 1, params)
    lo, hi = solid.bounds_mm()
    samples = _surface_samples(kind, params)
    assert np.all(samples >= lo - 1e-9) and np.all(samples <= hi + 1e-9)  # the bounds hold the surface
    p = rng.uniform(lo - 4, hi + 4, (3000, 3))
    nearest, _ = cKDTree(samples).query(p)
    d = np.abs(solid.signed(p))
    assert np.all(nearest >= d - EXACT_MM)  # nothing on the surface is nearer than the closed form
    assert np.all(nearest <= d + SAMPLED_MM)  # and the closed form's distance is attained
