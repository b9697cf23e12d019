"""The Recording as a flat dict of arrays (``timeseries.npz`` content). Pure: no file access.

Time series (T = steps + 1 rows): t (T,) s; poses (T, n, 3) true (x, y, theta); points (T, n, 2)
measured generator points P; targets (T, n, 2) centroids C; k_hat (T, n, 2); weights, deltas,
areas, masses, position_error (T, n); cost (T,); commands (T, n, 2) (v m/s, omega rad/s).
Constants: ids (n,), radii (n,) m, true_gain (n, 2), workspace (m, 2) vertices, workspace_area,
workspace_mass, dt. Cell frames, ragged, stored flat: frame_steps (F,) step indices;
frame_offsets (F, n + 1) so that the boundary of agent i at frame f is
frame_points[frame_offsets[f, i]:frame_offsets[f, i + 1]] (empty for an empty cell).
"""

from __future__ import annotations

import numpy as np

SERIES = ("t", "poses", "points", "targets", "k_hat", "weights", "deltas", "areas", "masses",
          "position_error", "cost", "commands")
"""Names of the per-step arrays of a Recording."""


def frames_flat(frames: dict, n_agents: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(frame_steps (F,), frame_offsets (F, n + 1), frame_points (N, 2)) from Recording.frames."""
    steps = np.array(sorted(frames), dtype=np.int64)
    offsets = np.zeros((len(steps), n_agents + 1), dtype=np.int64)
    chunks: list[np.ndarray] = []
    total = 0
    for f, k in enumerate(steps):
        polys = frames[int(k)]
        if len(polys) != n_agents:
            raise ValueError(f"frames[{k}]: expected {n_agents} cells, got {len(polys)}")
        offsets[f, 0] = total
        for i, pts in enumerate(polys):
            pts = np.empty((0, 2)) if pts is None else np.asarray(pts, dtype=float).reshape(-1, 2)
            chunks.append(pts)
            total += len(pts)
            offsets[f, i + 1] = total
    points = np.concatenate(chunks) if chunks else np.empty((0, 2))
    return steps, offsets, points


def frame_cells(arrays: dict, f: int) -> list[np.ndarray]:
    """The boundaries of frame ``f`` back from the flat arrays (inverse of :func:`frames_flat`)."""
    off = arrays["frame_offsets"][f]
    pts = arrays["frame_points"]
    return [pts[off[i]:off[i + 1]] for i in range(len(off) - 1)]


def timeseries_arrays(rec) -> dict[str, np.ndarray | np.float64]:
    """Every array of the Recording, plus its constants (float64 scalars) and flattened cell
    frames."""
    out: dict[str, np.ndarray | np.float64] = {name: np.asarray(getattr(rec, name)) for name in SERIES}
    out.update(ids=np.asarray(rec.ids), radii=np.asarray(rec.radii),
               true_gain=np.asarray(rec.true_gain),
               workspace=np.asarray(rec.workspace.vertices, dtype=float),
               workspace_area=np.float64(rec.workspace.area),
               workspace_mass=np.float64(rec.workspace_mass),
               dt=np.float64(rec.scenario.dt))
    steps, offsets, points = frames_flat(rec.frames, len(rec.ids))
    out.update(frame_steps=steps, frame_offsets=offsets, frame_points=points)
    return out
