"""The Kobuki drive and sensor model, the [sensing] table and the windowed estimator."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from bridge.kobuki.kinematics import TICKS_PER_M
from bridge.kobuki.odometry import wrap16
from simworld.world.dynamics import World
from simworld.world.kobuki import (
    KobukiWorld,
    encoder_ticks,
    firmware_angle_cdeg,
    firmware_angles_cdeg,
    firmware_stamps_ms,
    make_world,
    rate_limited_lag,
)
from swarm.estimation import HnnEstimator, Measurement, WindowedEstimator, WindowedParams
from swarm.mission import load_scenario
from swarm.mission.build import agent_params_of, drive_lag_s
from swarm.mission.scenario import parse_scenario
from swarm.mission.sensing import SENSING_PRESETS, SensingSpec, parse_sensing, sensing_preset
from swarm.validation import ScenarioError


# -- encoders and gyro ---------------------------------------------------------------------------
def test_encoder_ticks_by_hand():
    # 0.1 m = 1172.441658 ticks -> 1172; from 65000 that passes 0xFFFF: 66172 - 65536 = 636
    assert encoder_ticks(65000, 0.1) == 636
    assert encoder_ticks(0, 1.0) == 11724
    # backwards 1 mm = -11.72 ticks -> floor -12; from 5: -7 wraps to 65529
    assert encoder_ticks(5, -0.001) == 65529
    assert TICKS_PER_M == 11724.41658


def test_wraparound_is_undone_by_the_odometry_delta():
    assert wrap16(int(encoder_ticks(65000, 0.1)) - 65000) == 1172
    assert wrap16(int(encoder_ticks(5, -0.001)) - 5) == -12


def test_firmware_angle_wraps_at_180_degrees():
    assert firmware_angle_cdeg(math.radians(179.995)) == -18000 + 0  # rounds to 18000 -> -18000
    assert firmware_angle_cdeg(math.radians(-90.0)) == -9000
    assert firmware_angle_cdeg(math.radians(190.0)) == -17000


def test_packet_numbers_at_once_are_the_scalar_formulas():
    # the world computes every packet's angle and stamp in one array operation: the same
    # integers as Python's round (half to even) and % one by one, ties and wraps included
    rng = np.random.default_rng(7)
    heading = np.concatenate([rng.uniform(-20.0, 20.0, 20000),
                              np.radians(np.arange(-36000, 36001, 25) / 100.0 + 0.005),
                              [math.radians(179.995), math.radians(-180.0), 0.0]])
    want = [int(round(math.degrees(x) * 100.0) + 18000) % 36000 - 18000 for x in heading]
    assert firmware_angles_cdeg(heading).tolist() == want
    t = np.concatenate([rng.uniform(0.0, 200.0, 20000), np.arange(0, 70000) * 0.0005])
    assert firmware_stamps_ms(t).tolist() == [int(round(x * 1000.0)) & 0xFFFF for x in t]


def test_rate_limited_lag():
    v = np.array([0.0, 0.0])
    # a lag of 0.05 s over 5 ms moves 1 - exp(-0.1) = 9.5 % of the way, unless the limit binds
    out = rate_limited_lag(v, np.array([0.01, 1.0]), 0.005, 0.05, 0.5, 0.6)
    assert out[0] == pytest.approx(0.01 * (1 - math.exp(-0.1)))
    assert out[1] == pytest.approx(0.5 * 0.005)  # 0.095 m/s wanted, 2.5 mm/s allowed
    down = rate_limited_lag(np.array([1.0]), np.array([0.0]), 0.005, 0.0, 0.5, 0.6)
    assert down[0] == pytest.approx(1.0 - 0.6 * 0.005)


# -- the world ------------------------------------------------------------------------------------
def _quiet() -> SensingSpec:
    """A Kobuki model with no noise and no lag: only quantisation and sampling remain."""
    return dataclasses.replace(sensing_preset("kobuki"), motor_tau_s=0.0, linear_accel=100.0,
                               linear_decel=100.0, angular_accel=100.0, angular_decel=100.0,
                               slip_std=0.0, gyro_noise=0.0, gyro_bias_std=0.0)


def _odometry_in_world(w: KobukiWorld, start: np.ndarray) -> np.ndarray:
    """The odometry poses moved from their own frames into the world's (start pose)."""
    odo = w.odometry_poses()
    c, s = np.cos(start[:, 2]), np.sin(start[:, 2])
    x = start[:, 0] + c * odo[:, 0] - s * odo[:, 1]
    y = start[:, 1] + s * odo[:, 0] + c * odo[:, 1]
    return np.stack([x, y, odo[:, 2] + start[:, 2]], axis=1)


def test_odometry_round_trip_within_quantisation():
    start = np.array([[1.0, 2.0, 0.3], [4.0, 4.0, -2.0]])
    w = KobukiWorld(start, [[1.0, 1.0], [0.7, 0.7]], _quiet(), l=0.1, seed=3)
    w.step([[0.0, 0.0], [0.0, 0.0]], 0.1)  # the odometry's first packet at rest sets its origin
    for k in range(100):  # 5 s of arcs, reversing and turning on the spot
        cmd = [[0.3, 0.4 * math.sin(k / 10)], [-0.1 if k < 50 else 0.0, 1.0]]
        w.step(cmd, 0.05)
    w.step([[0.0, 0.0], [0.0, 0.0]], 0.1)  # stopped: the latest packets saw the whole motion
    est = _odometry_in_world(w, start)
    truth = w.poses
    # the counters are absolute, so quantisation does not accumulate: position errors stay
    # a few ticks (85 um each) plus the 0.01 deg heading steps times the distance travelled
    assert np.hypot(*(est[:, :2] - truth[:, :2]).T).max() < 2e-3
    dth = (est[:, 2] - truth[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dth).max() < math.radians(0.02)
    assert w.packets >= 2 * 5 * 50 - 2


def test_measured_twist_is_the_odometry_of_the_latest_packet():
    w = KobukiWorld([[0.0, 0.0, 0.0]], [[1.0, 1.0]], _quiet(), l=0.1, seed=1)
    for _ in range(20):
        w.step([[0.2, 0.0]], 0.05)
    v, omega = w.measured_twist[0]
    # one 20 ms packet sees 0.2 * 0.02 m = 46.9 ticks, i.e. 46 or 47: v within one tick / 20 ms
    assert abs(v - 0.2) <= 1.0 / TICKS_PER_M / 0.02 + 1e-12
    assert omega == 0.0


def test_motor_lag_and_limits_slow_the_start():
    spec = sensing_preset("kobuki")
    w = KobukiWorld([[0.0, 0.0, 0.0]], [[1.0, 1.0]], spec, l=0.1, seed=1)
    w.step([[0.6, 0.0]], 0.5)
    assert w.executed[0, 0] == pytest.approx(0.25, abs=1e-9)  # 0.5 m/s^2 for 0.5 s
    ideal = World([[0.0, 0.0, 0.0]], [[1.0, 1.0]], l=0.1)
    ideal.step([[0.6, 0.0]], 0.5)
    assert w.poses[0, 0] < 0.5 * ideal.poses[0, 0]


def test_same_seed_same_run_and_streams_per_robot():
    spec = sensing_preset("kobuki-harsh")

    def run(seed, ids):
        w = KobukiWorld([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], [[1.0, 1.0]] * 2, spec, l=0.1,
                        seed=seed, ids=ids)
        out = []
        for _ in range(30):
            w.step([[0.3, 0.2], [0.2, -0.3]], 0.05)
            out.append(w.measured_twist)
        return np.array(out)

    a, b = run(7, [1, 2]), run(7, [1, 2])
    assert np.array_equal(a, b)
    assert not np.array_equal(a, run(8, [1, 2]))
    c = run(7, [1, 9])  # robot 1 keeps its stream whoever else is in the fleet
    assert np.array_equal(a[:, 0], c[:, 0]) and not np.array_equal(a[:, 1], c[:, 1])


def test_make_world_ideal_is_the_plain_world():
    kobuki = load_scenario("turtlebot-2")  # the paper's scenarios measure with kobuki
    assert kobuki.sensing == sensing_preset("kobuki")
    assert isinstance(make_world(kobuki), KobukiWorld)
    sc = dataclasses.replace(kobuki, sensing=sensing_preset("ideal"))
    assert type(make_world(sc)) is World
    w = make_world(sc)
    w.step(np.array([[0.2, 0.1], [0.1, -0.2]]), 0.05)
    assert np.array_equal(w.measured_twist, w.executed)


# -- the [sensing] table --------------------------------------------------------------------------
def _scenario_data(sensing=None) -> dict:
    data = {
        "name": "t", "duration_s": 1.0, "control_hz": 20.0, "seed": 1,
        "workspace": {"polygon": [[0, 0], [4, 0], [4, 4], [0, 4]]},
        "params": {"k_w": 0.2, "kp": 1.0, "r_robot": 0.11, "l": 0.1, "alpha": 3000.0, "beta": 1.0},
        "robots": [{"id": 1, "pose": [1, 1, 0], "gain": [1, 1], "radius": 0.1}],
    }
    if sensing is not None:
        data["sensing"] = sensing
    return data


@pytest.mark.parametrize("preset", SENSING_PRESETS)
def test_every_preset_parses(preset):
    sc = parse_scenario(_scenario_data({"preset": preset}))
    assert sc.sensing == sensing_preset(preset)
    assert sc.sensing.as_dict()["preset"] == preset


def test_default_is_ideal_and_overrides_apply():
    assert parse_scenario(_scenario_data()).sensing.is_ideal
    spec = parse_sensing({"preset": "kobuki", "slip_std": 0.02, "motor_tau_s": 0})
    assert spec.slip_std == 0.02 and spec.motor_tau_s == 0.0 and spec.preset == "kobuki"
    harsh = sensing_preset("kobuki-harsh")
    kob = sensing_preset("kobuki")
    assert harsh.slip_std == 3 * kob.slip_std and harsh.gyro_noise == pytest.approx(3 * kob.gyro_noise)


@pytest.mark.parametrize("table, path", [
    ({"preset": "kobuki", "slip_std": -0.1}, "sensing.slip_std"),
    ({"preset": "kobuki", "feedback_hz": 0}, "sensing.feedback_hz"),
    ({"preset": "kobuki", "gyro_noise": "loud"}, "sensing.gyro_noise"),
    ({"preset": "kobuki", "wheel": 1}, "sensing.wheel"),
    ({"preset": "roomba"}, "sensing.preset"),
    ({"slip_std": 0.1}, "sensing.preset"),
    ({"preset": "ideal", "slip_std": 0.1}, "sensing.slip_std"),
    ("kobuki", "sensing"),
])
def test_broken_sensing_table_is_rejected_with_its_key_path(table, path):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(_scenario_data(table))
    assert str(exc.value).startswith(path + ":")


def test_wls_takes_its_lag_from_the_sensing_table():
    kob = load_scenario("turtlebot-2")  # its [sensing] table: the kobuki preset
    sc = dataclasses.replace(kob, sensing=sensing_preset("ideal"))
    assert agent_params_of(sc, "wls").estimator_params is None  # the defaults: no drive model
    assert kob.sensing == sensing_preset("kobuki")
    assert drive_lag_s(kob.sensing) == pytest.approx(0.05 + 0.02)
    assert agent_params_of(kob, "wls").estimator_params == pytest.approx(
        {"lag_s": drive_lag_s(kob.sensing), "hold_s": 3 * 0.07, "lag_spread_s": 0.02,
         "velocity_noise": 1 / (TICKS_PER_M * 0.02 * math.sqrt(12))})


# -- the windowed estimator -----------------------------------------------------------------------
def _synthetic(seed: int, gain: float, lag_s: float, steps: int = 600, dt: float = 0.05):
    """Samples of a robot closing in on its target: command r = -y of P decaying from 0.6 m
    with the closed loop's rate, the measured velocity gain times the lagged command plus
    encoder-like noise (quantised to 4.3 mm/s, plus 1 % slip)."""
    rng = np.random.default_rng(seed)
    direction = np.array([0.8, -0.6])
    q = np.zeros(2)
    out = []
    for k in range(steps):
        r = 0.6 * math.exp(-gain * k * dt / 4.0) * direction * (1 + 0.2 * math.sin(k / 7))
        q = q + (r - q) * (1.0 if lag_s == 0 else -math.expm1(-dt / lag_s))
        v = gain * q * (1 + 0.01 * rng.standard_normal(2))
        step = 1.0 / TICKS_PER_M / 0.02
        v = np.round(v / step + rng.uniform(-0.5, 0.5, 2)) * step
        out.append(Measurement(pdot=(float(v[0]), float(v[1])), y=(float(-r[0]), float(-r[1]))))
    return out


def _run(est, samples, dt=0.05):
    s = est.initial_state()
    for m in samples:
        s = est.step(s, m, dt)
    return est.gain(s)


def test_wls_converges_on_a_noisy_signal_where_the_hnn_does_not():
    gain = 0.8
    samples = _synthetic(5, gain, 0.07)
    wls = _run(WindowedEstimator(WindowedParams(lag_s=0.07, hold_s=0.5)), samples)
    hnn = _run(HnnEstimator(), samples)
    assert np.abs(wls / gain - 1).max() < 0.01
    assert np.abs(hnn / gain - 1).max() > 0.05  # it follows the last, slow and coarse samples


def test_wls_pairing_removes_the_lag_bias():
    gain = 1.0
    samples = _synthetic(2, gain, 0.07)
    paired = _run(WindowedEstimator(WindowedParams(lag_s=0.07)), samples)
    unpaired = _run(WindowedEstimator(WindowedParams(lag_s=0.0)), samples)
    assert np.abs(paired - gain).max() < np.abs(unpaired - gain).max()


def _approaches(seed: int, gain: float, lag_s: float, moves: int = 12, dt: float = 0.1):
    """Samples of a robot making ``moves`` closed-loop approaches (the command of P decaying
    from 0.3 m at the loop's rate, with a 2 cm wander of its target), through a drive of true
    lag ``lag_s``, with encoder-like noise (4.3 mm/s quantisation, 1 % slip), at 10 Hz."""
    rng = np.random.default_rng(seed)
    q = np.zeros(2)
    tick = 1.0 / TICKS_PER_M / 0.02
    out = []
    for _ in range(moves):
        a = rng.uniform(0.0, 2.0 * math.pi)
        r0 = 0.3 * np.array([math.cos(a), math.sin(a)])
        phase = rng.uniform(0.0, 2.0 * math.pi, 2)
        for k in range(40):
            t = k * dt
            r = r0 * math.exp(-gain * t) + 0.02 * np.sin(2.0 * math.pi * t / 1.5 + phase)
            q = q + (r - q) * -math.expm1(-dt / lag_s)
            v = gain * q * (1 + 0.01 * rng.standard_normal(2))
            v = np.round(v / tick + rng.uniform(-0.5, 0.5, 2)) * tick
            out.append(Measurement(pdot=(float(v[0]), float(v[1])), y=(float(-r[0]), float(-r[1]))))
    return out


@pytest.mark.parametrize("true_lag", [0.05, 0.09])
def test_wls_lag_fit_removes_the_bias_of_a_wrong_lag(true_lag):
    """A drive whose lag is 20 ms off the modelled 0.07 s biases the plain fit by 0.7-1.9 %,
    with the sign of the lag error, on every seed; the lag fit (lag_spread_s = 0.02 s) keeps
    every axis of every seed within 0.5 %."""
    gain = 0.9
    plain = WindowedEstimator(WindowedParams(lag_s=0.07, hold_s=0.21))
    fitted = WindowedEstimator(WindowedParams(lag_s=0.07, hold_s=0.21, lag_spread_s=0.02,
                                              velocity_noise=1.23e-3))
    sign = math.copysign(1.0, true_lag - 0.07)
    for seed in range(4):
        samples = _approaches(seed, gain, true_lag)
        old = _run(plain, samples, 0.1) / gain - 1.0
        new = _run(fitted, samples, 0.1) / gain - 1.0
        assert np.abs(old).max() > 0.005 and np.all(np.sign(old) == sign)
        assert np.abs(new).max() < 0.005


def test_wls_lag_fit_is_exact_on_a_matching_drive_and_needs_a_lag():
    est = WindowedEstimator(WindowedParams(lag_s=0.07, lag_spread_s=0.02))
    s = est.initial_state()
    q = np.zeros(2)
    for k in range(60):
        r = 0.3 * math.exp(-0.1 * k) * np.array([1.0, -0.5]) + 0.01 * math.sin(k / 3.0)
        q = q + (r - q) * -math.expm1(-0.1 / 0.07)
        s = est.step(s, Measurement(pdot=tuple(0.8 * q), y=tuple(-r)), 0.1)
    assert est.gain(s) == pytest.approx([0.8, 0.8], rel=1e-9)
    assert abs(est.lag_fit(s)[2]) < 1e-9  # no lag error to fit
    with pytest.raises(ValueError, match="lag_spread_s"):
        WindowedParams(lag_s=0.0, lag_spread_s=0.02)


def test_encoder_resolution_is_the_bridges():
    from swarm.mission.build import ENCODER_TICKS_PER_M

    assert ENCODER_TICKS_PER_M == TICKS_PER_M


def _turning(gain: float, lag_s: float, omega: float, steps: int = 200, dt: float = 0.05,
             speed: float = 0.3):
    """Samples of a robot that commands P at a constant speed along a circle (its heading turns
    at omega rad/s) through a drive that lags in the robot's frame: the body-frame lagged
    command, mapped with the heading at which each command was issued, times the gain."""
    q_body = np.zeros(2)
    follow = -math.expm1(-dt / lag_s)
    out = []
    for k in range(steps):
        th = omega * k * dt
        r = speed * np.array([math.cos(th), math.sin(th)])  # the command of P, world frame
        c, s = math.cos(th), math.sin(th)
        q_body = q_body + (np.array([c * r[0] + s * r[1], -s * r[0] + c * r[1]]) - q_body) * follow
        v = gain * np.array([c * q_body[0] - s * q_body[1], s * q_body[0] + c * q_body[1]])
        out.append((v, r, th))
    return out


def test_wls_lag_turns_with_the_robot():
    """The drive lags in the robot's frame: with the heading of each command the lag state turns
    with the robot and the fit is exact; without it (heading None) a lag of 0.07 s on a robot
    turning at 2.5 rad/s for 2 s leaves a bias of over 1 % (2.6 % on one axis)."""
    gain = 0.8
    est = WindowedEstimator(WindowedParams(lag_s=0.07))
    with_heading = without = est.initial_state()
    for v, r, th in _turning(gain, 0.07, 2.5, steps=40):
        pd, y = (float(v[0]), float(v[1])), (float(-r[0]), float(-r[1]))
        with_heading = est.step(with_heading, Measurement(pdot=pd, y=y, heading=th), 0.05)
        without = est.step(without, Measurement(pdot=pd, y=y), 0.05)
    assert est.gain(with_heading) == pytest.approx([gain, gain], rel=1e-9)
    assert np.abs(est.gain(without) / gain - 1).max() > 0.01
    with pytest.raises(ValueError, match="heading"):
        Measurement(pdot=(0.0, 0.0), y=(0.0, 0.0), heading=math.nan)


def test_wls_is_exact_on_ideal_samples_and_holds_at_rest():
    est = WindowedEstimator()
    s = est.initial_state()
    assert est.gain(s) == pytest.approx([1 / 0.3, 1 / 0.3])
    for k in range(10):
        r = 0.3 - 0.01 * k
        s = est.step(s, Measurement(pdot=(0.5 * r, -0.5 * r), y=(-r, r)), 0.05)
    assert est.gain(s) == pytest.approx([0.5, 0.5], rel=1e-12)
    held = est.step(s, Measurement(pdot=(0.0, 0.0), y=(0.0, 0.0)), 0.05)
    assert est.gain(held) == pytest.approx([0.5, 0.5], rel=1e-12)
    with pytest.raises(ValueError, match="lag_s"):
        WindowedParams(lag_s=-1.0)


# -- the command line -----------------------------------------------------------------------------
def test_run_with_sensing_flag_records_the_preset(tmp_path):
    from simworld.cli import main

    out = tmp_path / "run"
    assert main(["run", "turtlebot-2", "--sensing", "kobuki-harsh", "--estimator", "wls",
                 "--duration", "1", "--no-mcap", "--quiet", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())  # the flag over the file's kobuki
    assert s["sensing"]["preset"] == "kobuki-harsh"
    assert s["sensing"]["slip_std"] == pytest.approx(0.03)
    assert s["estimator"] == "wls"
    plain = tmp_path / "plain"  # no flag: the file's table, and the default estimator
    assert main(["run", "turtlebot-2", "--duration", "1", "--no-mcap", "--quiet", "--out",
                 str(plain)]) == 0
    s = json.loads((plain / "summary.json").read_text())
    assert s["sensing"]["preset"] == "kobuki" and s["sensing"]["slip_std"] == 0.01
    assert s["estimator"] == "wls"


# -- the statistics of simworld compare --seeds ------------------------------------------------
def _row(preset, est, seed, errors, settle, ratio, weight=-0.5, held=1.0):
    """One row of results.csv as the executor's result of that run would give it."""
    from simworld.experiments.table import flat_row

    return flat_row({"run_id": f"{preset}-{est}-seed{seed}", "wall_s": 1.0,
                     "parameters": {"scenario": "x", "preset": preset, "estimator": est,
                                    "seed": seed, "duration_s": None},
                     "raw": {"settling_s": {str(i): v for i, v in enumerate(settle)},
                             "final_error": {str(i): v for i, v in enumerate(errors)},
                             "weak_ratio": ratio, "weak_weight": weight, "weak_held": held,
                             "position_error_m": 0.01, "cost": 1.0}})


def test_compare_summary_pools_seeds_and_checks_the_targets():
    from simworld import sensing_compare as sc_cmp

    rows = [_row("ideal", "wls", s, [0.0] * 4, [0.1, 0.1], 0.10) for s in (1, 2)]
    rows += [_row("kobuki", "wls", 1, [0.001, 0.002, 0.003, 0.004], [1.0, 3.0], 0.101),
             _row("kobuki", "wls", 2, [0.001, 0.002, 0.003, 0.030], [2.0, None], 0.097, -0.505,
                  0.975)]
    rows.append({"run_id": "kobuki-wls-seed3", "error": "lost_worker: x", "preset": "kobuki",
                 "estimator": "wls", "seed": 3})  # a failed run: reported, not pooled
    assert [r["run_id"] for r in sc_cmp.failed(rows)] == ["kobuki-wls-seed3"]
    lines = sc_cmp.summarise(rows)
    k = next(s for s in lines if s["preset"] == "kobuki")
    assert k["seeds"] == 2 and k["robots"] == 4
    assert k["settling_median_s"] == 2.0 and k["not_settled"] == 1
    assert k["error_median"] == pytest.approx(0.0025)
    assert k["weak_ratio_vs_ideal_worst"] == pytest.approx(0.03)
    assert k["weak_weight_vs_ideal_worst"] == pytest.approx(0.01)   # -0.505 against -0.5
    assert k["weak_weight_vs_ideal_median"] == pytest.approx(0.005)
    assert k["weak_held_worst"] == pytest.approx(0.025)   # the 0.975 seed
    verdict = dict((w, ok) for w, _, ok in sc_cmp.verdicts(lines))
    assert verdict["kobuki: estimate settling median <= 2 s"] is True
    assert verdict["kobuki: error median <= 0.5 %"] is True
    assert verdict["kobuki: error p95 <= 1.5 %"] is False  # the 3 % sample
    assert verdict["kobuki: weak robot's ratio within 2 % of ideal (worst seed)"] is False
    assert verdict["kobuki: (equilibrium-free) weak robot's weight offset within 2 % of ideal "
                   "(worst seed)"] is True
    assert verdict["kobuki: (held configuration) weak robot's area, own / true-gain weights, "
                   "within 2 % (worst seed)"] is False
    section = sc_cmp.doc_section("x", "cmd", lines, "figures/p.png")
    doc = sc_cmp.splice("# R\n\ntext\n", "x", section)
    again = sc_cmp.splice(doc.replace("| 2 |", "| 3 |"), "x", section)
    assert again == doc and doc.count("BEGIN SENSING RESULTS x") == 1


def test_world_process_publishes_the_odometry_twist_with_kobuki_sensing():
    import time

    from simworld.process.drive import WorldNode
    from swarm import keys, wire

    sc = dataclasses.replace(load_scenario("turtlebot-2"), sensing=sensing_preset("kobuki"))
    node = WorldNode(sc, "t", 1 / 60, 1, time.time)
    assert isinstance(node.world, KobukiWorld)
    for k in range(60):
        cmd = wire.encode(wire.Cmd(wire.Header(1, 1, k, time.time()), 0.2, 0.0))
        node.tick(k / 60, [(keys.topic("t", 1, "cmd"), cmd, k / 60)])
    msgs = node.pose_messages(node.measured())
    pose = wire.decode_sample(msgs[0][0], msgs[0][1], "t", "pose", time.time(), node.index)
    assert (pose.v, pose.omega) == tuple(node.world.measured_twist[0])
    assert pose.v != node.world.executed[0, 0] and abs(pose.v - 0.9 * 0.2) < 0.02


def test_held_area_ratio_compares_the_weights_at_one_configuration():
    """The weak robot's area at fixed points: 1 with the true-gain weights, above 1 when its
    weight is too high; the true-gain weights keep the sum of the weights (eq. 38)."""
    from types import SimpleNamespace

    from simworld import sensing_compare as sc_cmp
    from swarm.geometry import Workspace

    gains = np.array([[0.9, 0.9], [1.0, 1.0]])
    w_star = sc_cmp.true_gain_weights(np.array([0.3, -0.3]), gains)
    assert w_star.sum() == pytest.approx(0.0, abs=1e-15)
    assert w_star[1] - w_star[0] == pytest.approx(math.hypot(1, 1) - math.hypot(0.9, 0.9))
    ws = Workspace([[0, 0], [2, 0], [2, 2], [0, 2]])

    def rec(weights):
        return SimpleNamespace(workspace=ws, points=np.array([[[1.0, 0.5], [1.0, 1.5]]]),
                               radii=np.array([0.1, 0.1]), weights=np.array([weights]),
                               true_gain=gains)

    assert sc_cmp.held_area_ratio(rec(w_star)) == pytest.approx(1.0, rel=1e-12)
    assert sc_cmp.held_area_ratio(rec(w_star + [0.02, -0.02])) > 1.01
    assert sc_cmp.held_area_ratio(rec(w_star + [-0.02, 0.02])) < 0.99


def test_wls_lag_fit_carried_by_the_state_is_the_fresh_solve():
    # the state keeps its lag fit while no sample is used; along a run with gated, idle and
    # used steps, every gain equals the solve of a copy without the kept fit
    est = WindowedEstimator(WindowedParams(lag_s=0.07, hold_s=0.21, lag_spread_s=0.02))
    other = WindowedEstimator(WindowedParams(lag_s=0.07, hold_s=0.21, lag_spread_s=0.05))
    rng = np.random.default_rng(3)
    s, carried = est.initial_state(), 0
    for k in range(400):
        r = (0.0, 0.0) if (k // 40) % 2 else (0.3 * math.sin(0.05 * k), 0.2)
        pdot = (0.5 * r[0] + 1e-3 * rng.standard_normal(), 0.5 * r[1])
        new = est.step(s, Measurement(pdot=pdot, y=(-r[0], -r[1]), heading=0.01 * k), 0.05)
        carried += new.fit is not None
        fresh = dataclasses.replace(new, fit=None)
        assert est.gain(new).tolist() == est.gain(fresh).tolist()
        assert other.gain(new).tolist() == other.gain(dataclasses.replace(new, fit=None)).tolist()
        assert est.gain(new).tolist() == est.gain(fresh).tolist()  # not the other's fit
        s = new
    assert carried > 100  # the idle stretches carried it
