"""Picture of a GPVD configuration: cells, uncertainty circles, sites and centroids."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def draw_obstacles(ax, ws) -> None:
    """Fill the obstacles of ``ws`` (a Workspace) dark grey with black edges on ``ax``: the
    union's rings (``Workspace.obstacle_rings``), holes left open (a map's walls around a
    room). Nothing without obstacles."""
    import shapely
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    if not getattr(ws, "has_obstacles", False):
        return
    for poly in shapely.get_parts(shapely.union_all(ws.obstacles)):
        rings = [np.asarray(r.coords, dtype=float) for r in [poly.exterior, *poly.interiors]]
        codes = np.concatenate([[MplPath.MOVETO] + [MplPath.LINETO] * (len(r) - 2)
                                + [MplPath.CLOSEPOLY] for r in rings])
        ax.add_patch(PathPatch(MplPath(np.concatenate(rings), codes), facecolor="0.35",
                               edgecolor="k", lw=0.8, zorder=2))


def _outline(cell):
    """A cell's polygon: a convex cell's, or a room cell's outline (``swarm.rooms.RoomCell``)."""
    return cell.outline() if hasattr(cell, "outline") else cell.polygon


def plot_cells(path: str | Path, cells, positions, radii, ws, title: str = "",
               ids=None) -> Path:
    """Write a PNG of the cells (filled), the uncertainty disks, the centroids and the
    workspace's obstacles to ``path``. A cell is a convex one (``polygon``) or a room's
    (``outline()``, ``swarm.rooms.RoomCell``).

    ``ids`` (optional): the robot id of each position, for the labels and the colours (default
    1..n), so that a robot keeps its colour when others come and go."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    wx, wy = np.append(ws.vertices[:, 0], ws.vertices[0, 0]), np.append(ws.vertices[:, 1],
                                                                           ws.vertices[0, 1])
    ax.fill(wx, wy, color="0.92", zorder=0, label="neutral region")
    ax.plot(wx, wy, color="k", lw=1.2)
    cmap = plt.get_cmap("tab20")
    keys = list(range(len(positions))) if ids is None else [int(i) - 1 for i in ids]
    for c in cells:
        if c.is_empty:
            continue
        import shapely

        for part in shapely.get_parts(_outline(c)):
            if not isinstance(part, shapely.Polygon) or part.is_empty:
                continue
            xy = np.asarray(part.exterior.coords)
            ax.fill(xy[:, 0], xy[:, 1], color=cmap(keys[c.index] % 20), alpha=0.55, lw=0)
            ax.plot(xy[:, 0], xy[:, 1], color=cmap(keys[c.index] % 20), lw=1.0)
        ax.plot(*c.centroid, marker="x", color="k", ms=6)
    draw_obstacles(ax, ws)
    for k, (p, r) in enumerate(zip(positions, radii)):
        ax.add_patch(plt.Circle(p, max(r, 1e-3), fill=False, color="k", lw=0.8))
        ax.plot(*p, marker="o", color="k", ms=2.5)
        ax.annotate(str(keys[k] + 1), p, xytext=(3, 3), textcoords="offset points", fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or "Guaranteed power Voronoi cells")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
