"""Workspace polygon: construction, orientation, validation."""

import numpy as np
import pytest

from swarm.geometry import Workspace


def test_rectangle_properties():
    ws = Workspace.rectangle(-1, 2, 3, 5)
    assert ws.area == pytest.approx(12.0)
    assert np.allclose(ws.centroid, [1.0, 3.5])
    assert ws.bounds == (-1.0, 2.0, 3.0, 5.0)
    assert ws.diameter == pytest.approx(5.0)
    assert ws.contains([[0, 3], [3, 5], [3.1, 5]]).tolist() == [True, True, False]


def test_clockwise_input_is_reoriented_and_collinear_points_dropped():
    ws = Workspace([(0, 0), (0, 1), (0, 2), (2, 2), (2, 0), (0, 0)])
    assert len(ws.vertices) == 4
    assert ws.area == pytest.approx(4.0)
    # Outward normals: every vertex satisfies n . v <= offset with equality on its edges.
    assert np.all(ws.vertices @ ws.normals.T <= ws.offsets + 1e-12)


@pytest.mark.parametrize("vertices, word", [
    ([(0, 0), (1, 0)], "at least 3"),
    ([(0, 0), (1, 1), (2, 2)], "degenerate"),
    ([(0, 0), (2, 0), (1, 0.2), (1, 2)], "convex"),
    ([(0, 0), (1, float("nan")), (0, 1)], "NaN"),
    ("square", "vertices"),
])
def test_bad_vertices(vertices, word):
    with pytest.raises(ValueError, match="vertices") as info:
        Workspace(vertices)
    assert word in str(info.value)


@pytest.mark.parametrize("args, name", [
    ((0, 0, 0, 1), "xmax"), ((0, 0, 1, -1), "ymax"), ((float("nan"), 0, 1, 1), "xmin"),
    ((0, "0", 1, 1), "ymin"),
])
def test_bad_rectangle(args, name):
    with pytest.raises(ValueError, match=name):
        Workspace.rectangle(*args)
