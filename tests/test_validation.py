"""swarm.validation: the readers (accept/reject), the NaN/inf policy, key paths, unknown keys, and
the error hierarchy every config and scenario loader raises."""

from __future__ import annotations

import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm.validation import (
    AgentConfigError,
    BridgeConfigError,
    ConfigError,
    InventoryError,
    ScenarioError,
    SuiteError,
    array,
    as_config_error,
    boolean,
    check_keys,
    choice,
    errors_as,
    get,
    grid,
    integer,
    item,
    join,
    number,
    numbers,
    read_toml,
    string,
    strings,
    table,
    vector,
)

NAN, INF = float("nan"), float("inf")


def _fails(fn, *args, match, **kwargs) -> ConfigError:
    with pytest.raises(ConfigError, match=match) as err:
        fn(*args, **kwargs)
    return err.value


# --- scalars ----------------------------------------------------------------------------------


def test_number_accepts_ints_and_floats_as_floats():
    assert number(3, "k") == 3.0 and isinstance(number(3, "k"), float)
    assert number(-0.25, "k") == -0.25
    assert number(np.float64(1.5), "k") == 1.5


@pytest.mark.parametrize("value", [True, False, "1", None, [1.0], {}])
def test_number_rejects_what_is_not_a_number(value):
    _fails(number, value, "a.b",
           match=rf"^a\.b: must be a number, got {value!r}".replace("[", r"\[").replace("]", r"\]"))


@pytest.mark.parametrize("kwargs, good, bad, message", [
    ({"gt": 0.0}, 1e-9, 0.0, r"must be > 0, got 0\.0"),
    ({"ge": 0.0}, 0.0, -0.1, r"must be >= 0, got -0\.1"),
    ({"lt": 1.0}, 0.999, 1.0, r"must be < 1, got 1\.0"),
    ({"le": 1.0}, 1.0, 1.5, r"must be <= 1, got 1\.5"),
    ({"ge": 0.0, "le": math.pi}, math.pi, 4.0, r"must be in \[0, 3\.14159\], got 4\.0"),
    ({"gt": 0.0, "le": 50.0}, 50, 0, r"must be in \(0, 50\], got 0"),
    ({"ge": 0.0, "lt": 1.0}, 0, 1.0, r"must be in \[0, 1\), got 1\.0"),
])
def test_number_bounds_name_the_bound_and_the_value(kwargs, good, bad, message):
    assert number(good, "x", **kwargs) == float(good)
    _fails(number, bad, "x", match="^x: " + message + "$", **kwargs)


def test_nan_is_never_accepted_and_infinity_only_when_asked():
    for allow in (False, True):
        _fails(number, NAN, "k", allow_inf=allow, match=r"^k: must be a finite number, got nan$")
    _fails(number, INF, "k", match=r"^k: must be a finite number, got inf$")
    _fails(number, -INF, "k", match=r"^k: must be a finite number, got -inf$")
    assert number(INF, "k", allow_inf=True) == INF
    assert number(-INF, "k", allow_inf=True) == -INF
    _fails(number, -INF, "k", allow_inf=True, gt=0.0, match=r"^k: must be > 0, got -inf$")  # bounds still apply
    # the composite readers never take infinity
    _fails(vector, [1.0, INF], "v", 2, match=r"^v\[1\]: must be a finite number")
    _fails(numbers, [NAN], "n", match=r"^n\[0\]: must be a finite number")
    _fails(grid, [[1.0, 2.0], [INF, 0.0]], "g", match=r"^g\[1\]\[0\]: must be a finite number")


def test_integer_is_an_int_and_never_a_bool_or_a_float():
    assert integer(7, "k") == 7 and integer(0, "k", ge=0) == 0
    _fails(integer, True, "k", match=r"^k: must be an integer, got True$")
    _fails(integer, 2.0, "k", match=r"^k: must be an integer, got 2\.0$")
    _fails(integer, "2", "k", match=r"^k: must be an integer")
    _fails(integer, -3, "robots[0].id", ge=0, le=2**31 - 1,
           match=r"^robots\[0\]\.id: must be in \[0, 2147483647\], got -3$")
    _fails(integer, 0, "seeds", ge=1, match=r"^seeds: must be >= 1, got 0$")


def test_boolean_string_and_choice():
    assert boolean(True, "b") is True and boolean(False, "b") is False
    for bad in (1, 0, "true", None):
        _fails(boolean, bad, "b", match=r"^b: must be true or false")
    assert string("x", "s") == "x" and string("", "s", nonempty=False) == "" and string("  ", "s") == "  "
    _fails(string, "", "s", match=r"^s: must not be empty$")
    _fails(string, "  ", "s", nonblank=True, match=r"^s: must not be empty$")
    _fails(string, 3, "s", match=r"^s: must be a string, got 3$")
    assert choice("ros2", "backend", ("kobuki", "ros2")) == "ros2"
    _fails(choice, "roomba", "backend", ("kobuki", "ros2"),
           match=r"^backend: must be one of kobuki, ros2, got 'roomba'$")
    _fails(choice, ["kobuki"], "backend", ("kobuki",), match=r"^backend: must be one of kobuki")


# --- tables, keys and key paths ---------------------------------------------------------------


def test_key_paths_join_tables_with_dots_and_count_array_positions_from_zero():
    assert join("", "robots") == "robots" and join("robots[3]", "radius") == "robots[3].radius"
    assert item("robots", 0) == "robots[0]" and item(item("values", 2), 1) == "values[2][1]"
    _fails(number, -0.1, join(item("robots", 3), "radius"), ge=0.0,
           match=r"^robots\[3\]\.radius: must be >= 0, got -0\.1$")


def test_table_and_unknown_and_missing_keys():
    assert table({"a": 1}, "t") == {"a": 1}
    _fails(table, [1], "params", match=r"^params: must be a table, got list$")
    _fails(table, 3, "cases[0]", form="a table ([[cases]])",
           match=r"^cases\[0\]: must be a table \(\[\[cases\]\]\), got int$")
    check_keys({"a": 1, "b": 2}, "t", required=("a",), optional=("b", "c"))
    _fails(check_keys, {"a": 1, "z": 2}, "t", ("a",), ("c", "b"),
           match=r"^t\.z: unknown key \(allowed: a, b, c\)$")  # allowed keys sorted
    _fails(check_keys, {"z": 2}, "", (), ("a",), match=r"^z: unknown key")  # top level: no leading dot
    _fails(check_keys, {"b": 1}, "t", ("a",), ("b",), match=r"^t\.a: missing required key$")
    # unknown keys are reported before missing ones
    _fails(check_keys, {"z": 1}, "t", ("a",), match=r"^t\.z: unknown key")
    _fails(check_keys, {"kind": "kill", "colour": 1}, "faults[0]", ("kind",), context="for kind 'kill'",
           match=r"^faults\[0\]\.colour: unknown key for kind 'kill' \(allowed: kind\)$")


def test_get_reads_present_keys_defaults_absent_ones_and_requires_the_rest():
    t = {"x": 2, "s": "a"}
    assert get(t, "x", number, gt=0.0) == 2.0
    assert get(t, "y", number, None) is None and get(t, "y", number, 0.5) == 0.5
    _fails(get, t, "x", number, parent="params", gt=5.0, match=r"^params\.x: must be > 5, got 2$")
    _fails(get, t, "y", number, parent="params", match=r"^params\.y: missing required key$")
    assert get(t, "s", choice, choices=("a", "b")) == "a"


# --- arrays -----------------------------------------------------------------------------------


def test_arrays_strings_and_vectors():
    assert array([1, 2], "a") == [1, 2] and array((1,), "a") == [1]
    _fails(array, "ab", "a", match=r"^a: must be an array, got 'ab'$")
    _fails(array, 3, "faults", form="an array of tables ([[faults]])", match=r"^faults: must be an array of tables")
    assert strings(["a", ""], "s") == ("a", "")
    _fails(strings, ["a", 1], "zenoh.listen", match=r"^zenoh\.listen\[1\]: must be a string, got 1$")
    _fails(strings, "tcp/x", "zenoh.listen", match=r"^zenoh\.listen: must be an array")
    assert vector([1, 2.5, 0], "pose", 3) == (1.0, 2.5, 0.0)
    _fails(vector, [1, 2], "pose", 3, match=r"^pose: must have 3 elements, got 2$")
    _fails(vector, [1, 2], "robots[0].pose", 3, form="[x, y, theta]",
           match=r"^robots\[0\]\.pose: must be \[x, y, theta\], got \[1, 2\]$")
    _fails(vector, [1.0, 0.0], "gain", 2, gt=0.0, match=r"^gain\[1\]: must be > 0, got 0\.0$")
    _fails(vector, [1.0, "a"], "gain", 2, match=r"^gain\[1\]: must be a number")


def test_numbers_and_grids_are_numpy_arrays():
    a = numbers([1, 2.5], "w", ge=0.0)
    assert isinstance(a, np.ndarray) and a.dtype == float and a.tolist() == [1.0, 2.5]
    _fails(numbers, [], "w", match=r"^w: must not be empty$")
    _fails(numbers, [1.0, -1.0], "w", ge=0.0, match=r"^w\[1\]: must be >= 0")
    g = grid([[1, 2], [3, 4]], "values")
    assert g.shape == (2, 2) and g.dtype == float and g[1, 0] == 3.0
    assert grid(np.array([[1, 2]]), "values").dtype == float
    _fails(grid, [[1.0, 2.0], [3.0]], "values",
           match=r"^values: rows must all have the same length, got lengths \[1, 2\]$")
    _fails(grid, [[1.0, 2.0, 3.0]], "means", columns=2, match=r"^means: each row must have 2 elements, got 3$")
    _fails(grid, [], "values", match=r"^values: must not be empty$")
    _fails(grid, [[]], "values", match=r"^values\[0\]: must not be empty$")
    _fails(grid, np.array([[1.0, NAN]]), "values", match=r"^values\[0\]\[1\]: must be a finite number, got nan$")
    _fails(grid, np.array(["a"]), "values", match=r"^values: must be a non-empty 2-D numeric array")


def test_the_toolkit_imports_no_numeric_kernels():
    code = ("import sys, swarm.validation, bridge.config; "
            "print(sorted(m for m in ('numpy', 'numba', 'simworld') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stderr


# --- errors -----------------------------------------------------------------------------------


def test_config_error_is_a_value_error_with_key_reason_and_file():
    e = ConfigError("must be >= 0, got -0.1", "robots[3].radius", Path("bad.toml"))
    assert isinstance(e, ValueError)
    assert (e.key, e.reason, e.file) == ("robots[3].radius", "must be >= 0, got -0.1", "bad.toml")
    assert str(e) == "bad.toml: robots[3].radius: must be >= 0, got -0.1"
    assert str(ConfigError("no such config file", "", "a.toml")) == "a.toml: no such config file"
    assert str(InventoryError("scenario: robots[0].pose: outside")) == "scenario: robots[0].pose: outside"
    again = pickle.loads(pickle.dumps(ScenarioError("r", "k", "f")))
    assert type(again) is ScenarioError and (again.reason, again.key, again.file) == ("r", "k", "f")


def test_one_subclass_per_file_kind():
    kinds = (ScenarioError, AgentConfigError, SuiteError, InventoryError, BridgeConfigError)
    assert all(issubclass(k, ConfigError) and issubclass(k, ValueError) for k in kinds)
    assert len(set(kinds)) == 5 and not any(issubclass(a, b) for a in kinds for b in kinds if a is not b)


def test_errors_as_converts_names_the_file_and_keeps_the_first_file():
    with pytest.raises(SuiteError) as err, errors_as(SuiteError, "s.toml"):
        number(-1, "seeds", ge=1)
    assert (err.value.key, err.value.file, str(err.value)) == ("seeds", "s.toml", "s.toml: seeds: must be >= 1, got -1")
    with pytest.raises(BridgeConfigError, match=r"^b\.toml: zenoh\.mode: bad$"), errors_as(BridgeConfigError, "b.toml"):
        raise AgentConfigError("bad", "zenoh.mode")  # another kind becomes this one
    with pytest.raises(ScenarioError, match=r"^inner\.toml: k: r$"), errors_as(ScenarioError, "outer.toml"):
        raise ScenarioError("r", "k", "inner.toml")

    @errors_as(InventoryError)
    def parse() -> None:
        integer("x", "robots[0].id")

    with pytest.raises(InventoryError, match=r"^robots\[0\]\.id: must be an integer"):
        parse()
    with pytest.raises(TypeError), errors_as(SuiteError):  # other errors pass untouched
        raise TypeError("not a config problem")


def test_as_config_error_reads_the_key_of_a_constructors_message():
    e = as_config_error(ValueError("zenoh.mode: must be peer, client or router, got 'x'"))
    assert (e.key, e.reason) == ("zenoh.mode", "must be peer, client or router, got 'x'")
    e = as_config_error(ValueError("groups: robot(s) [1] in more than one group"), "faults[0]")
    assert (e.key, e.reason) == ("faults[0].groups", "robot(s) [1] in more than one group")
    e = as_config_error(ValueError("need r0 >= 0, drift_per_m >= 0 and r_max >= r0"))
    assert (e.key, e.reason) == ("", "need r0 >= 0, drift_per_m >= 0 and r_max >= r0")


def test_read_toml_names_the_file(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text('a = 1\n[t]\nb = "x"\n')
    assert read_toml(good, SuiteError) == {"a": 1, "t": {"b": "x"}}
    with pytest.raises(SuiteError, match=r"absent\.toml: no such suite file$"):
        read_toml(tmp_path / "absent.toml", SuiteError, "suite")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = = 1\n")
    with pytest.raises(InventoryError, match=r"bad\.toml: invalid TOML"):
        read_toml(bad, InventoryError)
    bad.write_bytes(b'a = "\xff"\n')
    with pytest.raises(AgentConfigError, match=r"bad\.toml: cannot read"):
        read_toml(bad, AgentConfigError)


# --- every loader raises its own kind, naming the file ---------------------------------------

SCENARIO = """name = "t"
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


def _load_scenario(p):
    from swarm.mission.scenario import load_scenario
    return load_scenario(p)


def _load_agent(p):
    from swarm.config import load_agent_config
    return load_agent_config(p)


def _load_suite(p):
    from simworld.experiments.suite import load_suite
    return load_suite(str(p))


def _load_inventory(p):
    from deploy.inventory import load_inventory
    return load_inventory(p)


def _load_bridge(p):
    from bridge.config import load_config
    return load_config(p)


def _load_ros2(p):
    from bridge.config import load_ros2_config
    return load_ros2_config(p)


def _load_identity(p):
    from bridge.config import load_identity
    return load_identity(p)


INVENTORY = """fleet = "lab"
scenario = "turtlebot-2"
[[robots]]
id = 1
host = "tb@tb1.lab"
interface = "wlan0"
backend = "kobuki"
"""

# (loader, its error, a good file, (old, new) turning it bad, the key named)
LOADERS = [
    (_load_scenario, ScenarioError, SCENARIO, ("radius = 0.1", "radius = -0.5"), "robots[0].radius"),
    (_load_scenario, ScenarioError, SCENARIO + "[network]\nloss = 0.1\n", ("loss = 0.1", "loss = 2.0"), "network.loss"),
    (_load_scenario, ScenarioError, SCENARIO + '[[faults]]\nkind = "kill"\nat_s = 1.0\nrobot = 0\n',
     ("at_s = 1.0", "at_s = -1.0"), "faults[0].at_s"),
    (_load_agent, AgentConfigError, 'fleet = "lab"\nrobot = 1\nscenario = "paper-15"\n',
     ("robot = 1", "robot = 1\ncolour = 2"),
     "colour"),
    (_load_suite, SuiteError, 'name = "s"\n[[cases]]\nname = "k"\nkind = "kill"\n',
     ('kind = "kill"', 'kind = "meteor"'),
     "cases[0].kind"),
    (_load_inventory, InventoryError, INVENTORY, ('backend = "kobuki"', 'backend = "roomba"'), "robots[0].backend"),
    (_load_bridge, BridgeConfigError, "[kobuki]\nmax_v = 0.5\n", ("max_v = 0.5", "max_v = -1.0"), "max_v"),
    (_load_bridge, BridgeConfigError, "[kobuki]\nr0 = 0.05\n", ("r0 = 0.05", "r0 = 0.5\nr_max = 0.2"), ""),
    (_load_bridge, BridgeConfigError, "[kobuki]\nmax_v = 0.5\n", ("max_v = 0.5", "max_speed = 1.0"), "max_speed"),
    (_load_ros2, BridgeConfigError, "[ros2]\nresend_hz = 10.0\n", ("resend_hz = 10.0", "resend_hz = 0.0"), "resend_hz"),
    (_load_identity, BridgeConfigError, 'fleet = "lab"\nrobot = 1\n', ("robot = 1", "robot = 1\nstatus_hz = 100.0"),
     "status_hz"),
    (_load_identity, BridgeConfigError, 'fleet = "lab"\nrobot = 1\n', ("robot = 1", 'robot = 1\n[zenoh]\nmode = "x"'),
     "zenoh.mode"),
]


@pytest.mark.parametrize("load, kind, text, change, key", LOADERS)
def test_every_loader_raises_its_kind_naming_the_file_and_the_key(tmp_path, load, kind, text, change, key):
    p = tmp_path / "f.toml"
    p.write_text(text)
    load(p)  # the good file loads
    p.write_text(text.replace(*change))
    with pytest.raises(kind) as err:
        load(p)
    e = err.value
    assert type(e) is kind and e.file == str(p) and e.key == key and str(e).startswith(f"{p}: ")
    p.write_text("x = = 1\n")
    with pytest.raises(kind, match="invalid TOML"):
        load(p)


@pytest.mark.parametrize("load, kind, text, change, key", [
    (_load_scenario, ScenarioError, SCENARIO, ("radius = 0.1", "radius = nan"), "robots[0].radius"),
    (_load_scenario, ScenarioError, SCENARIO + "[network]\nloss = 0.1\n", ("loss = 0.1", "loss = nan"), "network.loss"),
    (_load_agent, AgentConfigError, 'fleet = "lab"\nrobot = 1\nscenario = "x"\n',
     ("robot = 1", "robot = 1\nstatus_hz = nan"),
     "status_hz"),
    (_load_suite, SuiteError, 'name = "s"\n[[cases]]\nname = "k"\nkind = "loss"\nseverity = 0.1\n', ("0.1", "nan"),
     "cases[0].severity"),
    (_load_inventory, InventoryError, INVENTORY + "radius = 0.1\n",
     ("radius = 0.1", "radius = nan"), "robots[0].radius"),
    # the one deliberate change: the bridge took NaN for these drive settings before
    (_load_bridge, BridgeConfigError, "[kobuki]\ndrift_per_m = 0.02\n", ("0.02", "nan"), "drift_per_m"),
    (_load_bridge, BridgeConfigError, "[kobuki]\nlinear_accel = 0.5\n", ("0.5", "nan"), "linear_accel"),
    (_load_ros2, BridgeConfigError, "[ros2]\nangular_decel = 4.2\n", ("4.2", "nan"), "angular_decel"),
    (_load_identity, BridgeConfigError, 'fleet = "lab"\nrobot = 1\nstatus_hz = 1.0\n', ("1.0", "nan"), "status_hz"),
])
def test_nan_is_rejected_by_every_loader(tmp_path, load, kind, text, change, key):
    p = tmp_path / "f.toml"
    p.write_text(text.replace(*change))
    with pytest.raises(kind, match=r"must be a finite number, got nan") as err:
        load(p)
    assert err.value.key == key


def test_the_bridge_keeps_accepting_infinity_where_it_always_did(tmp_path):
    from bridge.config import load_config

    p = tmp_path / "b.toml"
    p.write_text("[kobuki]\nmax_v = inf\nreconnect_interval_s = inf\nfirmware_major = -inf\n")
    cfg = load_config(p)
    assert cfg.core.max_v == INF and cfg.reconnect_interval_s == INF and cfg.kobuki.firmware_major is None
    for bad, key in (("stall_timeout_s = inf", "stall_timeout_s"), ("firmware_major = inf", "firmware_major"),
                     ("max_v = -inf", "max_v")):
        p.write_text(f"[kobuki]\n{bad}\n")
        with pytest.raises(BridgeConfigError) as err:
            load_config(p)
        assert err.value.key == key, str(err.value)


def test_the_pure_parsers_raise_their_kind_too():
    from bridge.config import BridgeConfig, Ros2Config, apply_ros2_settings, apply_settings
    from deploy.inventory import parse_inventory
    from simworld.experiments.suite import parse_suite
    from swarm.config import parse_agent_config
    from swarm.impairment import NetworkSpec, link_spec
    from swarm.mission.faults import parse_faults, parse_network
    from swarm.mission.scenario import parse_scenario

    cases = [
        (lambda: parse_scenario({"name": "x"}), ScenarioError, "duration_s"),
        (lambda: parse_network({"lossy": 0.1}), ScenarioError, "network.lossy"),
        (lambda: parse_faults([{"kind": "kill", "at_s": 1, "robot": 9}], [1], NetworkSpec()), ScenarioError,
         "faults[0].robot"),
        (lambda: parse_faults([{"kind": "partition", "at_s": 1, "groups": [[1], [1]]}], [1], NetworkSpec()),
         ScenarioError, "faults[0].groups"),
        (lambda: link_spec({"jitter_s": -1.0}, "faults[2]"), ScenarioError, "faults[2].jitter_s"),
        (lambda: parse_agent_config({"fleet": "lab", "robot": 1, "scenario": "x", "status_hz": 0}), AgentConfigError,
         "status_hz"),
        (lambda: parse_agent_config({"fleet": "l a b", "robot": 1, "scenario": "x"}), AgentConfigError, "fleet"),
        (lambda: parse_suite({"name": "s", "cases": [], "seeds": 1}), SuiteError, "cases"),
        (lambda: parse_inventory({"fleet": "lab", "scenario": "turtlebot-2", "robots": []}), InventoryError, "robots"),
        (lambda: apply_settings(BridgeConfig(), {"r0": "big"}), BridgeConfigError, "r0"),
        (lambda: apply_settings(BridgeConfig(), {"r0": 2.0, "r_max": 1.0}), BridgeConfigError, ""),
        (lambda: apply_ros2_settings(Ros2Config(), {"odom_topic": "/"}), BridgeConfigError, "odom_topic"),
    ]
    for call, kind, key in cases:
        with pytest.raises(kind) as err:
            call()
        assert type(err.value) is kind and err.value.key == key and err.value.file is None, str(err.value)
