"""The compiled pieces of the cell computation against independent brute force."""

import math

import numpy as np
import pytest
import shapely
from scipy.special import erf

from swarm.geometry import GaussianMixture, RasterDensity, Workspace, gpvd_cell
from swarm.geometry import cell as cell_module
from swarm.geometry.constraints import general_exit, pair_value, site_exit


def _brute_exit(site, row, ux, uy, t_max=40.0):
    """Exit of the ray p_i + t u from R_ij by fine scanning then bisection."""
    ts = np.linspace(0.0, t_max, 40001)
    g = np.array([pair_value(site[0] + t * ux, site[1] + t * uy, *site, *row) for t in ts])
    out = np.nonzero(g > 0)[0]
    if len(out) == 0:
        return math.inf
    lo, hi = ts[out[0] - 1], ts[out[0]]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if pair_value(site[0] + mid * ux, site[1] + mid * uy, *site, *row) > 0:
            hi = mid
        else:
            lo = mid
    return lo


def _random_pair(rng):
    while True:
        site = np.array([*rng.uniform(-2, 2, 2), rng.uniform(0, 0.5), rng.uniform(-1, 1)])
        row = np.array([*rng.uniform(-2, 2, 2), rng.choice([0.0, rng.uniform(0, 0.6)]),
                        rng.uniform(-1, 1)])
        if pair_value(site[0], site[1], *site, *row) < -1e-6:
            return site, row


def test_closed_form_exit_matches_brute_force():
    rng = np.random.default_rng(7)
    for _ in range(60):
        site, row = _random_pair(rng)
        phi = rng.uniform(0, 2 * np.pi)
        ux, uy = math.cos(phi), math.sin(phi)
        fast = site_exit(*site, *row, ux, uy)
        slow = _brute_exit(site, row, ux, uy)
        if math.isinf(slow):
            assert fast > 39.0
        else:
            assert fast == pytest.approx(slow, abs=1e-9)


def test_general_exit_agrees_with_closed_form_from_the_site():
    rng = np.random.default_rng(8)
    for _ in range(200):
        site, row = _random_pair(rng)
        phi = rng.uniform(0, 2 * np.pi)
        ux, uy = math.cos(phi), math.sin(phi)
        closed = site_exit(*site, *row, ux, uy)
        newton = general_exit(*site, *row, site[0], site[1], ux, uy, 50.0)
        if closed > 50.0:
            assert math.isinf(newton)
        else:
            assert newton == pytest.approx(closed, abs=1e-10)


def test_pruning_does_not_change_the_cell(monkeypatch):
    rng = np.random.default_rng(3)
    ws = Workspace.rectangle(0, 0, 30, 30)
    p = rng.uniform(0, 30, (100, 2))
    r = rng.uniform(0, 0.3, 100)
    w = rng.uniform(0, 1, 100)
    pruned = [gpvd_cell(i, p, r, w, ws) for i in range(0, 100, 7)]
    monkeypatch.setattr(cell_module, "N_NEAREST", 1000)
    full = [gpvd_cell(i, p, r, w, ws) for i in range(0, 100, 7)]
    for a, b in zip(pruned, full):
        assert a.area == pytest.approx(b.area, rel=1e-12, abs=1e-12)
        assert np.array_equal(a.neighbors, b.neighbors)


@pytest.mark.parametrize("tol", [1e-2, 1e-4])
def test_polygon_is_inscribed_within_tolerance(tol):
    rng = np.random.default_rng(11)
    ws = Workspace.rectangle(0, 0, 10, 10)
    p = rng.uniform(0, 10, (12, 2))
    r = rng.uniform(0, 0.3, 12)
    w = rng.uniform(0, 0.8, 12)
    for i in range(12):
        c = gpvd_cell(i, p, r, w, ws)
        if c.is_empty:
            continue
        pts = c.boundary_points(tol)
        poly = shapely.Polygon(pts)
        b = c.boundary
        # Dense exact boundary points: the radial function on each arc.
        for s, e, k in zip(b.starts, b.ends, b.which):
            phi = np.linspace(s, e, 400)
            rho = b.radius(phi, np.full(len(phi), k))
            q = b.pole + rho[:, None] * np.column_stack([np.cos(phi), np.sin(phi)])
            dist = shapely.distance(shapely.points(q), poly.exterior)
            assert dist.max() <= tol * (1 + 1e-6)
        # Polygon vertices satisfy eq. 1 (within rounding): they are in the closed cell.
        for q in pts:
            for j in range(12):
                if j != i:
                    assert pair_value(q[0], q[1], *p[i], r[i], w[i], *p[j], r[j], w[j]) < 1e-9
        assert poly.area <= c.area + 1e-12
        assert poly.area >= c.area - tol * poly.length


def test_gaussian_mass_of_a_rectangle_is_exact():
    ws = Workspace.rectangle(0, 0, 4, 3)
    gm = GaussianMixture([[1.0, 2.0], [3.5, 0.5]], [0.7, 0.4], [2.0, 1.5], baseline=0.05)
    whole = gpvd_cell(0, [[2.0, 1.5]], [0.0], [0.0], ws)
    mo = whole.moments(gm)

    def box_mass(mx, my, s):
        fx = 0.5 * (erf((4 - mx) / (s * np.sqrt(2))) - erf(-mx / (s * np.sqrt(2))))
        fy = 0.5 * (erf((3 - my) / (s * np.sqrt(2))) - erf(-my / (s * np.sqrt(2))))
        return fx * fy

    exact = 0.05 * 12 + 2.0 * box_mass(1.0, 2.0, 0.7) + 1.5 * box_mass(3.5, 0.5, 0.4)
    assert mo.mass == pytest.approx(exact, rel=1e-9)


def test_raster_moments_are_exact_on_the_polygon():
    rng = np.random.default_rng(4)
    ws = Workspace.rectangle(0, 0, 10, 10)
    p = rng.uniform(0, 10, (6, 2))
    r = np.full(6, 0.1)
    w = rng.uniform(0, 0.5, 6)
    ras = RasterDensity(rng.uniform(0, 2, (13, 17)), (0.5, 0.0, 9.0, 10.0))
    c = gpvd_cell(2, p, r, w, ws)
    pts = c.boundary_points(1e-3)
    poly = shapely.Polygon(pts)
    mass = fx = fy = 0.0
    dx, dy = 8.5 / 17, 10.0 / 13
    for j in range(13):
        for k in range(17):
            piece = poly.intersection(shapely.box(0.5 + k * dx, j * dy, 0.5 + (k + 1) * dx,
                                                  (j + 1) * dy))
            if piece.area > 0:
                v = ras.values[j, k] * piece.area
                mass += v
                fx += v * piece.centroid.x
                fy += v * piece.centroid.y
    m, mx, my, _ = ras.polygon_moments(pts, c.site)
    assert m == pytest.approx(mass, rel=1e-12)
    assert mx == pytest.approx(fx, rel=1e-12)
    assert my == pytest.approx(fy, rel=1e-12)


def test_uniform_second_moment_of_a_square():
    ws = Workspace.rectangle(0, 0, 2, 2)
    c = gpvd_cell(0, [[0.5, 0.5]], [0.0], [0.0], ws)
    # integral over [0,2]^2 of (x-0.5)^2 + (y-0.5)^2 = 2 * 2 * ((1.5^3 + 0.5^3) / 3)
    assert c.second == pytest.approx(4 * (1.5**3 + 0.5**3) / 3, rel=1e-12)
    assert c.area == pytest.approx(4.0, rel=1e-14)
    assert np.allclose(c.centroid, [1.0, 1.0], atol=1e-14)


def test_site_outside_the_workspace_still_gets_its_cell():
    ws = Workspace.rectangle(0, 0, 4, 4)
    p = np.array([[-0.05, 2.0], [3.0, 2.0]])
    c = gpvd_cell(0, p, [0.1, 0.1], [0.0, 0.0], ws)
    assert c.boundary is not None and not c.boundary.from_site
    # The part of S where d_1 - d_0 >= 0.2 (guaranteed Voronoi, equal weights), by raster.
    xs = (np.arange(2000) + 0.5) * 4 / 2000
    x, y = np.meshgrid(xs, xs)
    inside = np.hypot(x - 3.0, y - 2.0) - np.hypot(x + 0.05, y - 2.0) >= 0.2
    assert c.area == pytest.approx(inside.mean() * 16, rel=2e-3)
    assert c.centroid[0] == pytest.approx(x[inside].mean(), abs=2e-3)
