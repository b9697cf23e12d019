"""Map figures of a run: trajectories with the final cells (Fig 9), final GPD plot (Fig 16)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from simworld.outputs.report.plotting import agent_colour, pyplot, save
from swarm.rooms import RoomCell
from swarm.viz.cells import draw_obstacles, plot_cells


def fig_trajectories(rec, path: Path) -> Path:
    """Fig 9: robot trajectories (true axle centres, m), start (black) and end (red) circles,
    over the outlines of the final cells."""
    plt = pyplot()
    n = len(rec.ids)
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    v = np.asarray(rec.workspace.vertices)
    ax.plot(np.append(v[:, 0], v[0, 0]), np.append(v[:, 1], v[0, 1]), color="k", lw=1.2,
            zorder=3)
    draw_obstacles(ax, rec.workspace)
    last = max(rec.frames) if rec.frames else None
    for i in range(n):
        colour = agent_colour(i, n)
        cell = rec.cells[i] if rec.cells else None
        if cell is not None and not cell.is_empty:
            xy = np.asarray(cell.polygon.exterior.coords)
        elif last is not None and rec.frames[last][i] is not None:
            xy = np.vstack([rec.frames[last][i], rec.frames[last][i][:1]])
        else:
            xy = None
        if xy is not None and len(xy):
            ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=0.8, alpha=0.7)
        ax.plot(rec.poses[:, i, 0], rec.poses[:, i, 1], color=colour, lw=1.2)
        ax.plot(*rec.poses[0, i, :2], "o", mfc="none", mec="k", ms=6)
        ax.plot(*rec.poses[-1, i, :2], "o", mfc="none", mec="r", ms=6)
        if n <= 30:
            ax.annotate(str(rec.ids[i]), rec.poses[-1, i, :2], xytext=(3, 3),
                        textcoords="offset points", fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Trajectories and final cells (Fig. 9); start black, end red")
    return save(fig, path)


def fig_final_cells(rec, path: Path) -> Path:
    """Fig 16: the final GPVD cells with the uncertainty circles and centroids."""
    # Each agent computes its own cell as index 0 of its local configuration; plot_cells colours
    # by index, so give every cell its agent's position in the fleet.
    cells = [replace(c, index=i) for i, c in enumerate(rec.cells or [])
             if c is not None and not c.is_empty]
    if not cells and rec.frames:  # a room's run: the last frame's outlines
        cells = _frame_cells(rec)
    return plot_cells(path, cells, rec.points[-1], rec.radii, rec.workspace,
                      title=f"Final guaranteed power Voronoi cells, {rec.scenario.name} "
                            f"(t = {rec.t[-1]:g} s, Fig. 16)")



def _frame_cells(rec) -> list[RoomCell]:
    """The last recorded frame's cell outlines as cells to draw (index: the robot's position in
    the fleet; centroid: the outline's)."""
    import shapely

    last = rec.frames[max(rec.frames)]
    out = []
    for i, xy in enumerate(last):
        if xy is None or len(xy) < 3:
            continue
        poly = shapely.Polygon(xy)
        if not poly.is_valid:
            poly = shapely.make_valid(poly)
        if poly.is_empty or poly.area <= 0.0:
            continue
        c = shapely.get_coordinates(poly.centroid)[0]
        out.append(RoomCell(i, np.asarray(rec.points[-1, i]), float(rec.weights[-1, i]),
                            float(poly.area), 0.0, float(poly.area), c, poly, "outline"))
    return out
