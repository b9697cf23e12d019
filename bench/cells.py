"""Benchmark of guaranteed power Voronoi cells (paper eq. 1): accuracy and speed of
swarm.geometry.gpvd_cell against an independent adaptive-quadtree reference and two baselines.

    python bench/cells.py            # full run
    python bench/cells.py --quick    # short run
    python bench/cells.py --geodesic [--quick]   # geodesic cells in rooms (geodesic_bench)

Instances: 2 to 100 agents in a 10 m x 10 m workspace, in the categories listed in CATEGORIES
(overlapping disks, empty cells, a site outside its own cell, sites on the workspace boundary,
zero radii (power diagram), zero radii and weights (ordinary Voronoi), random radii 0-0.5 m and
weights). Targets: area relative error <= 1e-3 and centroid error <= 1 mm on every checked cell;
median time per cell (gpvd_cell + .area + .centroid) <= 200 us at 15 agents and <= 1 ms at 100;
speed-up over the 400 x 400 raster >= 20. Exit code 0 when every target is met, 1 otherwise.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

import geometry_reference as ref  # noqa: E402  (independent brute force, tests/)
from baselines import raster_cell, sampled_cell  # noqa: E402

SIDE = 10.0
HP = ref.rectangle(0.0, 0.0, SIDE, SIDE)

TARGET_AREA_REL = 1e-3
TARGET_CENTROID = 1e-3  # m
TARGET_T15 = 200e-6     # s per cell
TARGET_T100 = 1e-3      # s per cell
TARGET_SPEEDUP_RASTER = 20.0

CATEGORIES = ["random", "overlap", "empty", "site-outside", "boundary", "power", "voronoi"]


# ------------------------------------------------------------------------------------------
# Instances
# ------------------------------------------------------------------------------------------

def make_instance(cat: str, n: int, rng: np.random.Generator):
    """Returns positions, radii, weights and the indices of cells of special interest."""
    P = rng.uniform(0.5, SIDE - 0.5, (n, 2))
    R = rng.uniform(0.0, 0.5, n)
    W = rng.uniform(0.0, 2.0, n)
    special: list[int] = []
    if cat == "power":
        R[:] = 0.0
    elif cat == "voronoi":
        R[:] = 0.0
        W[:] = 0.0
    elif cat == "overlap" and n >= 2:
        # pairs of robots whose uncertainty disks overlap, random weights
        for a in range(0, n - 1, 2):
            if rng.random() < 0.5:
                R[a], R[a + 1] = rng.uniform(0.2, 0.5, 2)
                ang = rng.uniform(0, 2 * np.pi)
                D = rng.uniform(0.05, 0.95) * (R[a] + R[a + 1])
                P[a + 1] = np.clip(P[a] + D * np.array([np.cos(ang), np.sin(ang)]), 0, SIDE)
                special += [a, a + 1]
    elif cat == "empty" and n >= 2:
        # overlapping disks whose weights do not favour robot a: cell a is empty
        for a in range(0, n - 1, 3):
            R[a], R[a + 1] = rng.uniform(0.2, 0.5, 2)
            ang = rng.uniform(0, 2 * np.pi)
            D = rng.uniform(0.0, 1.0) * (R[a] + R[a + 1])
            P[a + 1] = np.clip(P[a] + D * np.array([np.cos(ang), np.sin(ang)]), 0, SIDE)
            W[a] = W[a + 1] - rng.uniform(0.0, 0.5)
            special += [a, a + 1]
    elif cat == "site-outside" and n >= 2:
        # disjoint disks, but w_j - w_i large: p_i is outside its own (non-empty) cell
        for a in range(0, n - 1, 3):
            R[a], R[a + 1] = rng.uniform(0.0, 0.3, 2)
            ang = rng.uniform(0, 2 * np.pi)
            D = R[a] + R[a + 1] + rng.uniform(0.1, 0.6)
            P[a + 1] = np.clip(P[a] + D * np.array([np.cos(ang), np.sin(ang)]), 0, SIDE)
            D = np.linalg.norm(P[a + 1] - P[a])
            gap = max(D - R[a + 1], 0) ** 2 - R[a] ** 2
            W[a] = 0.0
            W[a + 1] = gap + rng.uniform(0.5, 2.0)   # p_a out of its pairwise region with a+1
            special += [a]
    elif cat == "boundary":
        # sites on the workspace boundary, some exactly at corners
        m = max(1, n // 2)
        for a in range(m):
            k = rng.integers(4)
            s = rng.uniform(0, SIDE) if rng.random() < 0.8 else float(rng.integers(2)) * SIDE
            P[a] = [(s, 0.0), (SIDE, s), (s, SIDE), (0.0, s)][k]
            special.append(a)
    return P, R, W, sorted(set(special))


def instances(quick: bool, seed: int = 12345):
    rng = np.random.default_rng(seed)
    sizes = [2, 5, 15, 40, 100]
    reps = 1 if quick else 2
    out = []
    for n in sizes:
        for cat in CATEGORIES:
            for _ in range(reps):
                P, R, W, special = make_instance(cat, n, rng)
                out.append((cat, n, P, R, W, special))
    return out


def timing_instances(n: int, count: int, seed: int):
    rng = np.random.default_rng(seed)
    return [make_instance(CATEGORIES[k % len(CATEGORIES)], n, rng)[:3] for k in range(count)]


# ------------------------------------------------------------------------------------------
# Measurements
# ------------------------------------------------------------------------------------------

EMPTY_AREA = 1e-12  # m^2: a cell below this (e.g. a single point) counts as empty


def errors(area, centroid, m: ref.Moments):
    """(area relative error, centroid error in m, empty mismatch) of one result.

    The errors are None when the reference cell is empty; an empty mismatch is a cell that one of
    the two reports empty and the other does not.
    """
    ref_empty = m.mass <= EMPTY_AREA
    got_empty = not area > EMPTY_AREA
    if ref_empty:
        return None, None, not got_empty
    if got_empty:
        return 1.0, math.inf, True
    return (abs(area - m.mass) / m.mass,
            float(np.linalg.norm(np.asarray(centroid) - m.centroid)), False)


def time_calls(fn, calls, repeat=1):
    """Median wall time of fn(*args) over calls, each call timed separately."""
    ts = []
    for _ in range(repeat):
        for args in calls:
            t0 = time.perf_counter()
            fn(*args)
            ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short run (fewer instances and cells)")
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--geodesic", action="store_true",
                    help="benchmark the geodesic cells in rooms with obstacles instead")
    args = ap.parse_args(argv)
    quick = args.quick
    if args.geodesic:
        from geodesic_bench import run as run_geodesic

        return run_geodesic(quick)

    try:
        import swarm.geometry as geo
        gpvd_cell, Workspace = geo.gpvd_cell, geo.Workspace
    except (ImportError, AttributeError) as exc:  # pragma: no cover
        print(f"swarm.geometry not available ({exc}); nothing to benchmark")
        return 2
    ws = Workspace.rectangle(0.0, 0.0, SIDE, SIDE)

    def ours(i, P, R, W):
        c = gpvd_cell(i, P, R, W, ws)
        return c.area, c.centroid

    verts = HP.vertices
    ref_kw = dict(leaf_abs=2e-3, leaf_rel=2e-4, sub=4) if quick else dict(leaf_abs=1e-3,
                                                                           leaf_rel=1e-4, sub=4)
    cells_per_instance = 3 if quick else 6
    t_start = time.perf_counter()

    # ---------------- accuracy -----------------
    rng = np.random.default_rng(args.seed + 1)
    acc = {"swarm.geometry": [], "raster": [], "sampled": []}
    mismatch = {k: 0 for k in acc}
    worst = {"swarm.geometry": None}
    per_cat = {c: [0, 0.0, 0.0] for c in CATEGORIES}
    n_empty = n_outside = 0
    refs_checked = []
    for cat, n, P, R, W, special in instances(quick, args.seed):
        pick = list(special[:cells_per_instance])
        rest = [k for k in rng.permutation(n) if k not in pick]
        pick += rest[: max(0, cells_per_instance - len(pick))]
        for i in pick:
            m = ref.cell_moments(i, P, R, W, HP, **ref_kw)
            refs_checked.append((cat, n, i, P, R, W, m))
            if m.mass <= EMPTY_AREA:
                n_empty += 1
            elif not ref.predicate(P[i][None], i, P, R, W, HP)[0]:
                n_outside += 1
            for name, fn in (("swarm.geometry", ours),
                             ("raster", lambda *a: raster_cell(*a, verts)),
                             ("sampled", lambda *a: sampled_cell(*a, verts))):
                ea, ec, mis = errors(*fn(i, P, R, W), m)
                mismatch[name] += int(mis)
                if ea is None:
                    continue
                acc[name].append((ea, ec))
                if name == "swarm.geometry":
                    pc = per_cat[cat]
                    pc[0] += 1
                    pc[1] = max(pc[1], ea)
                    pc[2] = max(pc[2], ec)
                    if worst[name] is None or max(ea / TARGET_AREA_REL, ec / TARGET_CENTROID) > \
                            worst[name][0]:
                        worst[name] = (max(ea / TARGET_AREA_REL, ec / TARGET_CENTROID),
                                       cat, n, i, ea, ec)

    # reference self-check: halve the leaf on a few cells; exact polygons for r = 0
    self_diff_a = self_diff_c = 0.0
    for _cat, _n, i, P, R, W, m in refs_checked[:: max(1, len(refs_checked) // (6 if quick else 16))]:
        m2 = ref.cell_moments(i, P, R, W, HP, leaf_abs=ref_kw["leaf_abs"] / 2,
                              leaf_rel=ref_kw["leaf_rel"] / 2, sub=4)
        if m.mass > 0:
            self_diff_a = max(self_diff_a, abs(m2.mass - m.mass) / m.mass)
            self_diff_c = max(self_diff_c, float(np.linalg.norm(m2.centroid - m.centroid)))
    exact_a = exact_c = 0.0
    for cat, _n, i, P, _R, W, m in refs_checked:
        if cat in ("power", "voronoi") and m.mass > 0:
            poly = ref.power_cells(P, W, HP)[i]
            exact_a = max(exact_a, abs(poly.area - m.mass) / poly.area)
            exact_c = max(exact_c, float(np.linalg.norm(
                np.array(poly.centroid.coords[0]) - m.centroid)))

    # ---------------- speed -----------------
    n_inst = 6 if quick else 20
    repeat = 3 if quick else 5
    timing = {}
    for n in (15, 100):
        inst = timing_instances(n, n_inst, args.seed + n)
        calls = [(i, P, R, W) for P, R, W in inst for i in range(n)]
        for i, P, R, W in calls[: 2 * n]:  # warm up
            ours(i, P, R, W)
        t_ours = time_calls(ours, calls, repeat)
        # baselines on a subset of the same calls
        sub = calls[:: max(1, len(calls) // (12 if quick else 40))]
        t_ras = time_calls(lambda *a: raster_cell(*a, verts), sub)
        t_smp = time_calls(lambda *a: sampled_cell(*a, verts), sub)
        timing[n] = (t_ours, t_ras, t_smp, len(calls) * repeat, len(sub))

    # ---------------- report -----------------
    def agg(name):
        a = np.array([e[0] for e in acc[name]])
        c = np.array([e[1] for e in acc[name]])
        return np.median(a), a.max(), np.median(c), c.max()

    def fmt_t(t):
        return f"{t * 1e6:9.0f} us" if t < 1e-2 else f"{t * 1e3:9.2f} ms"

    print(f"GPVD cell benchmark ({'quick' if quick else 'full'}), {platform.processor() or platform.machine()}"
          f", python {platform.python_version()}, numpy {np.__version__}")
    print(f"accuracy: {len(refs_checked)} cells from {len(instances(quick, args.seed))} instances "
          f"(n = 2..100; {n_empty} empty, {n_outside} with the site outside its cell); errors over "
          f"the non-empty ones")
    print(f"reference: adaptive quadtree with interval bounds, boundary leaves of side <= "
          f"min({ref_kw['leaf_abs']:.0e} m, {ref_kw['leaf_rel']:.0e} x extent) clipped by the "
          f"tangent line, {ref_kw['sub']}x{ref_kw['sub']} samples near vertices")
    print(f"timing: median per cell over {timing[15][3]} calls (n=15) and {timing[100][3]} calls "
          f"(n=100); baselines over {timing[15][4]} / {timing[100][4]} cells")
    print()
    hdr = (f"{'method':<34}{'t/cell n=15':>14}{'t/cell n=100':>14}{'area rel err':>22}"
           f"{'centroid err (m)':>22}{'empty':>8}{'speed-up':>18}")
    sub_hdr = (f"{'':<34}{'median':>14}{'median':>14}{'median / max':>22}{'median / max':>22}"
               f"{'wrong':>8}{'n=15 / n=100':>18}")
    print(hdr)
    print(sub_hdr)
    print("-" * len(hdr))
    rows = [("swarm.geometry.gpvd_cell", "swarm.geometry", 0),
            ("(a) raster 400x400, eq. 1 numpy", "raster", 1),
            ("(b) sampled boundaries + shapely", "sampled", 2)]
    for label, name, k in rows:
        ma, xa, mc, xc = agg(name)
        t15, t100 = timing[15][k], timing[100][k]
        if k == 0:
            sp = f"{'1 / 1':>18}"
        else:
            sp = f"{t15 / timing[15][0]:>8.0f}x /{t100 / timing[100][0]:>6.0f}x"
            sp = f"{sp:>18}"
        print(f"{label:<34}{fmt_t(t15):>14}{fmt_t(t100):>14}{ma:>10.1e} / {xa:<9.1e}"
              f"{mc:>10.1e} / {xc:<9.1e}{mismatch[name]:>8d}{sp}")
    print("-" * len(hdr))
    print("swarm.geometry max errors per category (area rel / centroid m, cells):  " + ", ".join(
        f"{c} {v[1]:.0e}/{v[2]:.0e} ({v[0]})" for c, v in per_cat.items()))
    print(f"reference self-check: leaf halved -> max area rel diff {self_diff_a:.1e}, centroid "
          f"{self_diff_c:.1e} m; vs exact r = 0 polygons -> area rel {exact_a:.1e}, centroid "
          f"{exact_c:.1e} m")
    print(f"(run time {time.perf_counter() - t_start:.0f} s)")
    print()

    _, xa, _, xc = agg("swarm.geometry")
    checks = [
        ("empty cells agree with the reference", mismatch["swarm.geometry"] == 0,
         f"{mismatch['swarm.geometry']} mismatches"),
        ("area relative error <= 1e-3 (max)", xa <= TARGET_AREA_REL, f"{xa:.1e}"),
        ("centroid error <= 1 mm (max)", xc <= TARGET_CENTROID, f"{xc * 1e3:.2e} mm"),
        ("median time per cell at 15 agents <= 200 us", timing[15][0] <= TARGET_T15,
         f"{timing[15][0] * 1e6:.0f} us"),
        ("median time per cell at 100 agents <= 1 ms", timing[100][0] <= TARGET_T100,
         f"{timing[100][0] * 1e6:.0f} us"),
        ("speed-up over raster >= 20x (n=15 and n=100)",
         min(timing[15][1] / timing[15][0], timing[100][1] / timing[100][0])
         >= TARGET_SPEEDUP_RASTER,
         f"{min(timing[15][1] / timing[15][0], timing[100][1] / timing[100][0]):.0f}x"),
    ]
    ok = True
    for label, passed, val in checks:
        ok &= bool(passed)
        print(f"[{'PASS' if passed else 'FAIL'}] {label}: {val}")
    if worst["swarm.geometry"] is not None and not (xa <= TARGET_AREA_REL and xc <= TARGET_CENTROID):
        _, cat, n, i, ea, ec = worst["swarm.geometry"]
        print(f"  worst cell: category {cat}, n = {n}, i = {i}: area rel {ea:.2e}, centroid {ec:.2e} m")
    print("all targets met" if ok else "TARGETS NOT MET")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
