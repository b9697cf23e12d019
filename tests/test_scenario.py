"""Tests of swarm.mission.scenario: bundled scenarios, the schema, and named errors for bad input."""

from __future__ import annotations

import copy
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm.mission.scenario import (
    GaussianMixtureSpec,
    RasterDensitySpec,
    UniformDensitySpec,
    bundled_scenarios,
    load_scenario,
    parse_scenario,
    resolve_scenario,
    scenario_dirs,
)

REPO_SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
BUNDLED = ("paper-15", "paper-15-5x5", "turtlebot-2", "hotspot-15", "scale-100", "scale-50",
           "scale-200", "scale-1000")
PAPER_PARAMS = dict(k_w=0.2, kp=(1.0, 1.0), r_robot=0.11, l=0.1, alpha=3000.0, beta=1.0)


def _base() -> dict:
    return {
        "name": "test",
        "duration_s": 10.0,
        "control_hz": 20.0,
        "seed": 1,
        "workspace": {"polygon": [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]},
        "params": {"k_w": 0.2, "kp": [1.0, 1.0], "r_robot": 0.11, "l": 0.1, "alpha": 3000.0, "beta": 1.0},
        "robots": [{"id": k + 1, "pose": [0.5 + 0.7 * k, 0.5, 0.0], "gain": [1.0, 1.0], "radius": 0.1}
                   for k in range(4)],
    }


# --- bundled scenarios ------------------------------------------------------------------------


def test_all_bundled_scenarios_are_listed_and_live_in_the_top_level_folder():
    assert set(BUNDLED) <= set(bundled_scenarios())
    assert REPO_SCENARIOS in scenario_dirs()
    for name in BUNDLED:
        assert resolve_scenario(name) == REPO_SCENARIOS / f"{name}.toml"


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_scenario_loads_and_is_physically_consistent(name):
    scn = load_scenario(name)
    assert scn.name == name
    assert REPO_SCENARIOS.joinpath(f"{name}.toml").read_text().startswith(f"# {name}:")  # origin comment
    poly = scn.polygon_array()
    poses, radii, gains = scn.poses(), scn.radii(), scn.gains()
    assert poses.shape == (scn.n_robots, 3) and np.all(radii > 0) and np.all(gains > 0)
    # The disks of radius rho = l + r_robot around each offset point P lie in S and do not overlap.
    rho = scn.params.collision_radius
    p = poses[:, :2] + scn.params.l * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    assert np.all(p - rho >= lo) and np.all(p + rho <= hi)
    d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p)) * 1e9
    assert d.min() >= 2 * rho
    assert scn.params.physics_hz >= scn.control_hz and scn.n_steps == round(scn.duration_s * scn.control_hz)


def test_paper_scenarios_match_section_5():
    for name, side in (("paper-15", 10.0), ("paper-15-5x5", 5.0)):
        scn = load_scenario(name)
        assert scn.n_robots == 15 and scn.control_hz == 20.0 and scn.duration_s == 60.0
        assert np.allclose(np.ptp(scn.polygon_array(), axis=0), [side, side])
        for key, value in PAPER_PARAMS.items():
            assert getattr(scn.params, key) == value
        assert scn.params.v_max == 0.65
        assert np.allclose(scn.radii(), 0.1)
        gains = scn.gains()
        assert np.array_equal(gains[0], [0.5, 0.5]) and np.all(gains[1:] == 1.0)
        assert scn.robots[0].id == 1 and isinstance(scn.density, UniformDensitySpec)


def test_turtlebot_hotspot_and_scale_scenarios():
    tb = load_scenario("turtlebot-2")
    assert tb.n_robots == 2 and np.allclose(np.ptp(tb.polygon_array(), axis=0), [2.0, 2.0])
    assert np.array_equal(tb.gains(), [[0.9, 0.9], [1.0, 1.0]]) and tb.params.alpha == 3000.0
    hot = load_scenario("hotspot-15")
    assert hot.n_robots == 15 and isinstance(hot.density, GaussianMixtureSpec)
    assert 2 <= len(hot.density.means) <= 3 and hot.density.kind == "gaussian_mixture"
    assert np.all(hot.density.sigmas > 0) and hot.density.baseline >= 0
    big = load_scenario("scale-100")
    assert big.n_robots == 100 and np.allclose(np.ptp(big.polygon_array(), axis=0), [30.0, 30.0])
    assert len(set(big.ids().tolist())) == 100
    for n in (50, 200, 1000):  # at paper-15's density, 15 robots per 100 m^2
        scn = load_scenario(f"scale-{n}")
        side = np.ptp(scn.polygon_array(), axis=0)
        assert scn.n_robots == n and len(set(scn.ids().tolist())) == n
        assert n / (side[0] * side[1]) == pytest.approx(0.15, rel=1e-3)


def test_load_by_name_and_by_path_agree_and_results_are_frozen(tmp_path):
    by_name = load_scenario("hotspot-15")
    by_path = load_scenario(REPO_SCENARIOS / "hotspot-15.toml")
    assert by_name == by_path and hash(by_name) == hash(by_path)
    with pytest.raises(AttributeError):
        by_name.seed = 3  # type: ignore[misc]
    with pytest.raises(ValueError):
        by_name.density.means[0, 0] = 1.0
    assert by_name != load_scenario("paper-15")


def test_installed_location_is_searched_after_the_repository(tmp_path, monkeypatch):
    installed = tmp_path.joinpath("share", "swarm-gpvd", "scenarios")
    installed.mkdir(parents=True)
    shutil.copy(REPO_SCENARIOS / "turtlebot-2.toml", installed / "only-installed.toml")
    text = (REPO_SCENARIOS / "turtlebot-2.toml").read_text().replace('name = "turtlebot-2"', 'name = "shadow"')
    (installed / "paper-15.toml").write_text(text)
    monkeypatch.setattr(sys, "prefix", str(tmp_path))
    assert installed in scenario_dirs()
    assert load_scenario("only-installed").n_robots == 2
    assert load_scenario("paper-15").name == "paper-15"  # the repository copy wins
    assert "only-installed" in bundled_scenarios()


# --- parse_scenario: valid variants ---------------------------------------------------------


def test_defaults_and_scalar_kp():
    data = _base()
    data["params"]["kp"] = 2.0
    scn = parse_scenario(data)
    assert scn.params.kp == (2.0, 2.0)
    assert scn.params.v_max == 0.65 and scn.params.omega_max == math.pi and scn.params.physics_hz == 200.0
    assert isinstance(scn.density, UniformDensitySpec)
    assert scn.localisation.tau_s == 5.0 and scn.localisation.heading_bound_rad == 0.0
    assert scn.localisation.drift is True
    assert scn.dt == pytest.approx(0.05) and scn.n_steps == 200


def test_closing_vertex_and_orientation_are_accepted():
    data = _base()
    data["workspace"]["polygon"] = [[0.0, 0.0], [0.0, 4.0], [4.0, 4.0], [4.0, 0.0], [0.0, 0.0]]
    scn = parse_scenario(data)
    assert len(scn.polygon) == 4
    data["workspace"]["polygon"] = [[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]  # collinear
    assert len(parse_scenario(data).polygon) == 5


def test_gaussian_mixture_and_raster_data():
    data = _base()
    data["density"] = {"kind": "gaussian_mixture", "means": [[1.0, 1.0], [3.0, 3.0]], "sigmas": [0.5, 1.0]}
    g = parse_scenario(data).density
    assert np.array_equal(g.weights, [1.0, 1.0]) and g.baseline == 0.0 and g.means.shape == (2, 2)
    data["density"] = {"kind": "raster", "values": [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]], "bounds": [0.0, 0.0, 4.0, 4.0]}
    r = parse_scenario(data).density
    assert isinstance(r, RasterDensitySpec) and r.values.shape == (2, 3) and r.values[1, 0] == 3.0
    assert r.bounds == (0.0, 0.0, 4.0, 4.0)


# --- parse_scenario: named errors -------------------------------------------------------------


def _set(path, value):
    def mutate(d):
        *parents, last = path
        for key in parents:
            d = d[key]
        d[last] = value

    return mutate


def _delete(path):
    def mutate(d):
        *parents, last = path
        for key in parents:
            d = d[key]
        del d[last]

    return mutate


BAD = [
    (_set(("colour",), "red"), r"^colour: unknown key"),
    (_set(("params", "gain"), 1.0), r"^params\.gain: unknown key"),
    (_set(("robots", 2, "speed"), 1.0), r"^robots\[2\]\.speed: unknown key"),
    (_delete(("params", "k_w")), r"^params\.k_w: missing required key"),
    (_delete(("robots",)), r"^robots: missing required key"),
    (_delete(("robots", 1, "radius")), r"^robots\[1\]\.radius: missing required key"),
    (_set(("robots", 3, "radius"), -0.1), r"^robots\[3\]\.radius: must be >= 0, got -0\.1"),
    (_set(("robots", 3, "radius"), "0.1"), r"^robots\[3\]\.radius: must be a number"),
    (_set(("duration_s",), "60"), r"^duration_s: must be a number"),
    (_set(("duration_s",), 0.0), r"^duration_s: must be > 0"),
    (_set(("control_hz",), True), r"^control_hz: must be a number"),
    (_set(("params", "l"), float("nan")), r"^params\.l: must be a finite number"),
    (_set(("params", "alpha"), float("inf")), r"^params\.alpha: must be a finite number"),
    (_set(("params", "beta"), -1.0), r"^params\.beta: must be > 0"),
    (_set(("params", "kp"), [1.0, -1.0]), r"^params\.kp\[1\]: must be > 0"),
    (_set(("params", "kp"), [1.0, 1.0, 1.0]), r"^params\.kp: must have 2 elements"),
    (_set(("params", "physics_hz"), 10.0), r"^params\.physics_hz: must be >= control_hz"),
    (_set(("params",), 3), r"^params: must be a table"),
    (_set(("seed",), -1), r"^seed: must be >= 0"),
    (_set(("seed",), 1.5), r"^seed: must be an integer"),
    (_set(("name",), ""), r"^name: must not be empty"),
    (_set(("name",), 7), r"^name: must be a string"),
    (_set(("description",), 7), r"^description: must be a string"),
    (_set(("robots",), []), r"^robots: at least one robot"),
    (_set(("robots",), 3), r"^robots: must be an array"),
    (_set(("robots", 0), "robot"), r"^robots\[0\]: must be a table"),
    (_set(("robots", 2, "id"), 1), r"^robots\[2\]\.id: duplicate id 1 \(also robots\[0\]\.id\)"),
    (_set(("robots", 2, "id"), -3), r"^robots\[2\]\.id: must be >= 0"),
    (_set(("robots", 2, "id"), 2.0), r"^robots\[2\]\.id: must be an integer"),
    (_set(("robots", 1, "pose"), [11.0, 2.0, 0.0]), r"^robots\[1\]\.pose: \(x, y\) = \(11, 2\) lies outside"),
    (_set(("robots", 1, "pose"), [1.0, 2.0]), r"^robots\[1\]\.pose: must have 3 elements"),
    (_set(("robots", 1, "pose"), [1.0, 2.0, float("nan")]), r"^robots\[1\]\.pose\[2\]: must be a finite"),
    (_set(("robots", 1, "pose"), [0.6, 0.5, 0.0]), r"^robots\[1\]\.pose: body overlaps robots\[0\]"),
    (_set(("robots", 0, "gain"), [1.0, 0.0]), r"^robots\[0\]\.gain\[1\]: must be > 0"),
    (_set(("robots", 0, "gain"), 1.0), r"^robots\[0\]\.gain: must be an array"),
    (_set(("workspace",), [1, 2]), r"^workspace: must be a table"),
    (_set(("workspace", "polygon"), [[0, 0], [4, 0], [1, 1], [0, 4]]),
     r"^workspace\.polygon: must be a convex polygon"),
    (
        _set(("workspace", "polygon"), [[np.cos(a), np.sin(a)] for a in np.arange(5) * 4 * np.pi / 5]),
        r"^workspace\.polygon: must be a convex polygon",  # a pentagram turns left everywhere
    ),
    (_set(("workspace", "polygon"), [[0, 0], [4, 0]]), r"^workspace\.polygon: needs at least 3"),
    (_set(("workspace", "polygon"), [[0, 0], [2, 2], [4, 4]]), r"^workspace\.polygon: degenerate polygon"),
    (_set(("workspace", "polygon"), [[0, 0], [4, 0], [4, 0], [0, 4]]),
     r"^workspace\.polygon: vertices 1 and 2 coincide"),
    (_set(("workspace", "polygon"), [[0, 0], [4, 0], [4, "a"]]), r"^workspace\.polygon\[2\]\[1\]: must be a number"),
    (_set(("density",), {"kind": "fractal"}), r"^density\.kind: must be one of uniform, gaussian_mixture, raster"),
    (_set(("density",), {}), r"^density\.kind: missing required key"),
    (_set(("density",), {"kind": "uniform", "level": 2}), r"^density\.level: unknown key"),
    (
        _set(("density",), {"kind": "gaussian_mixture", "means": [[1, 1], [2, 2]], "sigmas": [0.5]}),
        r"^density\.sigmas: must have one entry per mean \(2\), got 1",
    ),
    (
        _set(("density",), {"kind": "gaussian_mixture", "means": [[1, 1], [2, 2]], "sigmas": [0.5, -0.5]}),
        r"^density\.sigmas\[1\]: must be > 0",
    ),
    (
        _set(("density",), {"kind": "gaussian_mixture", "means": [[1, 1, 1]], "sigmas": [0.5]}),
        r"^density\.means: each row must have 2 elements",
    ),
    (
        _set(("density",), {"kind": "gaussian_mixture", "means": [[1, 1]], "sigmas": [0.5], "weights": [0.0]}),
        r"^density\.weights: all weights and the baseline are zero",
    ),
    (
        _set(("density",), {"kind": "gaussian_mixture", "means": [[1, 1]], "sigmas": [0.5], "baseline": -1}),
        r"^density\.baseline: must be >= 0",
    ),
    (
        _set(("density",), {"kind": "raster", "values": [[1.0, -2.0]], "bounds": [0, 0, 4, 4]}),
        r"^density\.values\[0\]\[1\]: must be >= 0",
    ),
    (
        _set(("density",), {"kind": "raster", "values": [[1.0, 2.0], [3.0]], "bounds": [0, 0, 4, 4]}),
        r"^density\.values: rows must all have the same length",
    ),
    (
        _set(("density",), {"kind": "raster", "values": [[0.0, 0.0]], "bounds": [0, 0, 4, 4]}),
        r"^density\.values: all values are zero",
    ),
    (
        _set(("density",), {"kind": "raster", "values": [[1.0]], "bounds": [0, 0, 3, 4]}),
        r"^density\.bounds: must cover the workspace",
    ),
    (
        _set(("density",), {"kind": "raster", "values": [[1.0]], "bounds": [4, 0, 0, 4]}),
        r"^density\.bounds: xmax must exceed xmin",
    ),
    (
        _set(("density",), {"kind": "raster", "file": "d.npy", "bounds": [0, 0, 4, 4]}),
        r"^density\.file: files are read by load_scenario",
    ),
    (_set(("localisation",), {"heading_bound_rad": 4.0}),
     r"^localisation\.heading_bound_rad: must be in \[0, 3\.14159\], got 4\.0"),
    (_set(("localisation",), {"tau_s": 0}), r"^localisation\.tau_s: must be > 0"),
    (_set(("localisation",), {"sigma": 1}), r"^localisation\.sigma: unknown key"),
    (_set(("localisation",), {"drift": "no"}), r"^localisation\.drift: "),
]


@pytest.mark.parametrize("mutate, message", BAD)
def test_bad_input_names_its_key_path(mutate, message):
    data = copy.deepcopy(_base())
    mutate(data)
    with pytest.raises(ValueError, match=message):
        parse_scenario(data)


def test_base_mapping_is_valid():
    # the error cases above mutate exactly one thing of this mapping
    assert parse_scenario(_base()).n_robots == 4


# --- load_scenario: files ---------------------------------------------------------------------

TOML_HEAD = """name = "file-test"
duration_s = 5.0
control_hz = 20.0
seed = 3

[workspace]
polygon = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]

[params]
k_w = 0.2
kp = 1.0
r_robot = 0.11
l = 0.1
alpha = 3000.0
beta = 1.0

[[robots]]
id = 0
pose = [1.0, 1.0, 0.0]
gain = [1.0, 1.0]
radius = 0.1
"""


def test_errors_in_files_name_the_file_and_the_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(TOML_HEAD.replace("radius = 0.1", "radius = -0.5"))
    with pytest.raises(ValueError, match=r"bad\.toml: robots\[0\]\.radius: must be >= 0, got -0\.5"):
        load_scenario(path)
    path.write_text(TOML_HEAD.replace("seed = 3", "seed = = 3"))
    with pytest.raises(ValueError, match=r"bad\.toml: invalid TOML"):
        load_scenario(path)
    path.write_text(TOML_HEAD.replace("beta = 1.0", "beta = nan"))
    with pytest.raises(ValueError, match=r"params\.beta: must be a finite number"):
        load_scenario(path)


def test_missing_files_and_names(tmp_path):
    with pytest.raises(FileNotFoundError, match="paper-15"):
        load_scenario("no-such-scenario")
    with pytest.raises(FileNotFoundError, match="not found"):
        load_scenario(tmp_path / "absent.toml")


@pytest.mark.parametrize("suffix", [".npy", ".csv", ".txt"])
def test_raster_density_from_a_file(tmp_path, suffix):
    values = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    sub = tmp_path / "maps"
    sub.mkdir()
    if suffix == ".npy":
        np.save(sub / f"d{suffix}", values)
    else:
        np.savetxt(sub / f"d{suffix}", values, delimiter="," if suffix == ".csv" else " ")
    density = f'\n[density]\nkind = "raster"\nfile = "maps/d{suffix}"\nbounds = [0.0, 0.0, 4.0, 4.0]\n'
    path = tmp_path / "raster.toml"
    path.write_text(TOML_HEAD + density)
    scn = load_scenario(path)
    assert isinstance(scn.density, RasterDensitySpec) and np.array_equal(scn.density.values, values)


def test_raster_file_errors(tmp_path):
    path = tmp_path / "raster.toml"
    both = '\n[density]\nkind = "raster"\nfile = "d.npy"\nvalues = [[1.0]]\nbounds = [0, 0, 4, 4]\n'
    path.write_text(TOML_HEAD + both)
    with pytest.raises(ValueError, match=r"density: give either values or file, not both"):
        load_scenario(path)
    missing = '\n[density]\nkind = "raster"\nfile = "absent.npy"\nbounds = [0, 0, 4, 4]\n'
    path.write_text(TOML_HEAD + missing)
    with pytest.raises(ValueError, match=r"density\.file: cannot read"):
        load_scenario(path)
    (tmp_path / "d.png").write_bytes(b"\x89PNG")
    path.write_text(TOML_HEAD + missing.replace("absent.npy", "d.png"))
    with pytest.raises(ValueError, match=r"density\.file: unsupported file type"):
        load_scenario(path)
    np.save(tmp_path / "nan.npy", np.array([[1.0, np.nan]]))
    path.write_text(TOML_HEAD + missing.replace("absent.npy", "nan.npy"))
    with pytest.raises(ValueError, match=r"density\.values\[0\]\[1\]: must be a finite number"):
        load_scenario(path)


def test_localisation_drift_can_be_switched_off():
    data = _base()
    data["localisation"] = {"drift": False}
    assert parse_scenario(data).localisation.drift is False
