"""Workloads run under both kernel modes (``tests/test_kernels_aot.py``): every number they
produce, as a flat dict of arrays, so that the two runs can be compared bit for bit.

``python tests/aot_cases.py OUT.npz agent|lockstep`` runs one part in a fresh process (the test
sets ``SWARM_KERNELS=aot`` for it) and writes the arrays, plus ``mode``, whether numba was
imported by the agent part, and how the agent's kernels were bound.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: Random configurations of the agent step (each stepped several times).
N_CASES = 120
STEPS = 4


def _polygon(rng):
    """A 10 m square, or a random convex polygon around (5, 5)."""
    if rng.random() < 0.6:
        return np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    k = int(rng.integers(5, 9))
    ang = np.sort(rng.uniform(0, 2 * np.pi, k))
    rad = rng.uniform(4.0, 6.0, k)
    return np.column_stack([5 + rad * np.cos(ang), 5 + rad * np.sin(ang)])


def agent_cases(n_cases: int = N_CASES, steps: int = STEPS) -> dict[str, np.ndarray]:
    """Agent.step on random fleets: every density kind, estimator and weight law; clustered,
    overlapping and stale neighbours; raw cell arrays and every field of the result."""
    from scipy.spatial import ConvexHull

    from swarm.agent import Agent, AgentParams, Neighbour
    from swarm.geometry import GaussianMixture, RasterDensity, Workspace
    from swarm.weights import WeightParams

    out: dict[str, np.ndarray] = {}
    rng = np.random.default_rng(20261214)
    for case in range(n_cases):
        pts = _polygon(rng)
        ws = Workspace(pts[ConvexHull(pts).vertices])
        xmin, ymin, xmax, ymax = ws.bounds
        kind = case % 3
        density = None
        if kind == 1:
            k = int(rng.integers(1, 4))
            density = GaussianMixture(rng.uniform(2, 8, (k, 2)), rng.uniform(0.5, 2.5, k),
                                      rng.uniform(0.5, 5, k), float(rng.uniform(0, 0.2)))
        elif kind == 2:
            density = RasterDensity(rng.uniform(0.1, 2.0, (12, 15)), (xmin, ymin, xmax, ymax))
        est = ("hnn", "base", "explicit")[case % 3 if case % 2 else (case // 2) % 3]
        law = "pierson" if case % 5 == 0 else "paper"
        params = AgentParams(weights=WeightParams(law=law), estimator=est,
                             neighbour_timeout_s=0.5)
        n = int(rng.integers(1, 22))
        centre = rng.uniform([xmin, ymin], [xmax, ymax])
        spread = rng.choice([0.3, 1.5, 10.0])
        pos = np.clip(centre + spread * rng.standard_normal((n + 1, 2)), [xmin, ymin],
                      [xmax, ymax])
        radii = rng.choice([0.0, 0.05, 0.3], n + 1) * rng.random(n + 1)
        weights = rng.uniform(-0.5, 1.5, n + 1) * (rng.random() < 0.7)
        agent = Agent(0, params, ws, density)
        st = agent.initial_state(float(weights[0]))
        pose = np.array([pos[0, 0], pos[0, 1], rng.uniform(-np.pi, np.pi)])
        for s in range(steps):
            t = 0.05 * s
            stamps = t - rng.choice([0.0, 0.1, 0.6], n, p=[0.7, 0.2, 0.1])
            nbs = [Neighbour(j + 1, (float(pos[j + 1, 0]), float(pos[j + 1, 1])),
                             float(radii[j + 1]), float(weights[j + 1]),
                             float(rng.uniform(-0.3, 0.3)), float(stamps[j]),
                             tuple(int(v) for v in rng.choice(n + 1, 3)))
                   for j in range(n)]
            if n and rng.random() < 0.1:  # a repeated id, as a restarted peer briefly shows
                nbs.append(nbs[0])
            twist = rng.uniform([-0.3, -1.0], [0.3, 1.0])
            res = agent.step(st, pose, twist, float(radii[0]), nbs, t)
            key = f"a{case:03d}s{s}"
            out[key + "cmd"] = np.array([res.v, res.omega, res.weight, res.delta,
                                         res.command.scale, float(res.command.guarded),
                                         *res.command.point_velocity, *res.point, *res.target,
                                         *res.k_hat, res.state.weight.w])
            out[key + "nbs"] = np.array(res.state.cell_neighbours, dtype=np.int64)
            d = res.diagnostics
            out[key + "diag"] = np.array([d["empty_cell"], d["site_outside_cell"],
                                          d["neighbours_used"], d["neighbours_dropped"],
                                          ("", "power-cell", "voronoi-cell", "hold",
                                           "uniform-centroid").index(d["fallback"])])
            if res.cell is not None:
                b = res.cell.boundary
                out[key + "fl"], out[key + "it"] = b._fl, b._it
                out[key + "verts"] = res.cell.vertices
                out[key + "poly"] = res.cell.boundary_points(1e-3)
                if density is not None:
                    m = res.cell.moments(density)
                    out[key + "mom"] = np.array([m.mass, *m.centroid, m.second])
            st = res.state
            pose = pose + np.array([0.05 * res.v * np.cos(pose[2]),
                                    0.05 * res.v * np.sin(pose[2]), 0.05 * res.omega])
            pos[1:] += 0.02 * rng.standard_normal((n, 2))
    return out


def api_cases() -> dict[str, np.ndarray]:
    """The public functions that call exported kernels directly (cells, control, neuron)."""
    from swarm import control
    from swarm.estimation import neuron_flow
    from swarm.geometry import Workspace, gpvd_cells

    out: dict[str, np.ndarray] = {}
    rng = np.random.default_rng(7)
    ws = Workspace.rectangle(0, 0, 10, 10)
    for c in range(10):
        n = int(rng.integers(2, 30))
        cells = gpvd_cells(rng.uniform(0, 10, (n, 2)), rng.uniform(0, 0.4, n),
                           rng.uniform(0, 1, n), ws)
        for i, cell in enumerate(cells):
            out[f"g{c}_{i}"] = np.array([cell.area, *cell.centroid, cell.second])
            if not cell.is_empty:
                out[f"g{c}_{i}p"] = cell.boundary_points(1e-4)
        q, r = rng.uniform(0, 10, (5, 2)), control.ControlParams().rho + rng.uniform(0, 0.3, 5)
        cmd = control.unicycle_command((5.0, 5.0, 0.3 * c), rng.uniform(0, 10, 2), 0.05,
                                       others=q, radii=r)
        g = control.unicycle_command((5.0, 5.0, 0.3 * c), rng.uniform(0, 10, 2), 0.05,
                                     safety=None).point_velocity
        out[f"u{c}"] = np.array([cmd.v, cmd.omega, *cmd.point_velocity, cmd.scale,
                                 float(cmd.guarded), *g,
                                 *control.saturate(0.3 * c, 1.0 - 0.2 * c, 0.5, 1.0)])
        out[f"n{c}"] = np.array([neuron_flow(float(rng.normal()), float(rng.normal()),
                                             float(rng.normal()), 0.05, 3000.0, 1.0)])
        # the array forms of the kinematic maps (one row per robot, as the simulator calls them)
        poses = rng.uniform(-7, 7, (n, 3))
        out[f"k{c}p"] = control.offset_point(poses, 0.1)
        out[f"k{c}u"] = np.stack(control.unicycle_from_point_velocity(rng.normal(size=(n, 2)),
                                                                      poses[:, 2], 0.1))
        out[f"k{c}s"] = np.stack(control.saturate(rng.normal(scale=2, size=n),
                                                  rng.normal(scale=5, size=n), 0.65, 3.0))
    return out


def lockstep_cases(duration_s: float | None = None) -> dict[str, np.ndarray]:
    """Short lockstep runs (the world's kernels stay on the JIT; the agents' come from the build
    in ``aot`` mode): every recorded series. ``duration_s`` shortens them (s)."""
    from simworld.lockstep import run_lockstep
    from swarm.mission.scenario import load_scenario

    out: dict[str, np.ndarray] = {}
    for name, est, dur in (("paper-15", "hnn", 4.0), ("hotspot-15", "base", 1.0)):
        rec = run_lockstep(load_scenario(name), est, duration_s=min(dur, duration_s or dur))
        for field in ("poses", "points", "targets", "k_hat", "weights", "deltas", "areas",
                      "masses", "position_error", "cost", "commands"):
            out[f"{name}-{est}-{field}"] = np.asarray(getattr(rec, field))
    return out


def bindings() -> dict[str, str]:
    """How the agent process's kernels are bound: 'aot', 'pending' or 'jit' per export."""
    import importlib

    from swarm import kernels

    out = {}
    for full in kernels.exports():
        mod, _, fn = full.rpartition(".")
        obj = getattr(importlib.import_module(mod), fn)
        if isinstance(obj, kernels._Kernel):
            out[full] = "aot" if obj._impl is not None \
                and type(obj._impl).__name__ == "builtin_function_or_method" else "pending"
        else:
            out[full] = "jit"
    return out


def main(argv: list[str]) -> int:
    path, part = argv[0], argv[1]
    if part == "agent":
        data = agent_cases()
        data.update(api_cases())
    else:
        data = lockstep_cases()
    from swarm import kernels

    meta = {"mode": kernels.mode(), "numba": "numba" in sys.modules,
            "llvmlite": "llvmlite" in sys.modules, "bindings": bindings()}
    np.savez(path, __meta__=np.array(repr(meta)), **data)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
