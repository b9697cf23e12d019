"""The ``[sensing]`` table of a scenario: what a robot's drive measures, by named preset.

``ideal`` is the world as it always was: the agent's measured twist is the twist the wheels
executed, exactly K times the command. ``kobuki`` and ``kobuki-harsh`` select the Kobuki model of
``simworld.world.kobuki``: the executed twist lags the command (a first-order lag on each wheel,
rate limited), wheel encoders (11724.41658 ticks/m, 16-bit counters) and the gyro heading
(0.01 deg) are sampled at the base's 50 Hz feedback rate on a clock of their own, and the twist
handed to the agent is what the bridge's odometry (``bridge.kobuki.odometry``) computes from
them. Units: s, m/s^2, rad/s^2, deg/s, deg/s/sqrt(Hz); slip is relative (1 = 100 %).

Where the values come from (see docs/sensing.md for the table):

- acceleration limits: kobuki_core's AccelerationLimiter defaults (0.5 m/s^2, 3.5 rad/s^2,
  decelerations 0.6 and 4.2), the same defaults as ``bridge.acceleration_limiter.LimiterConfig``;
- feedback rate 50 Hz, encoder resolution and counter width: Kobuki protocol documentation;
- gyro rate noise 0.03 deg/s/sqrt(Hz): the rate noise density of the ST L3G4200D, whose
  8.75 mdeg/s per digit is the Kobuki's raw gyro scale;
- motor time constant, slip and residual gyro bias are not documented for the Kobuki: the
  nominal values (0.05 s, 1 % slip with a 0.5 s correlation time, 0.05 deg/s bias) are our
  assumptions, stated as such. ``kobuki-harsh`` triples every noise (slip, gyro noise, bias)
  and doubles the lag: a slippery floor and a worn base.

A file gives ``preset`` and may override any parameter of a Kobuki preset; ``ideal`` takes no
overrides. Bad values raise ``ScenarioError`` with the key path (``sensing.slip_std: ...``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from swarm.validation import check_keys, choice, fail, number, table

SENSING_PRESETS = ("ideal", "kobuki", "kobuki-harsh")
"""Names of the sensing presets."""


@dataclass(frozen=True)
class SensingSpec:
    """Parameters of the drive and sensor model of every robot (units in the field comments)."""

    preset: str = "ideal"
    motor_tau_s: float = 0.05        # s, first-order lag of each wheel's speed
    linear_accel: float = 0.5        # m/s^2, increase of v (kobuki_core AccelerationLimiter)
    linear_decel: float = 0.6        # m/s^2, decrease of v
    angular_accel: float = 3.5       # rad/s^2, increase of omega
    angular_decel: float = 4.2       # rad/s^2, decrease of omega
    feedback_hz: float = 50.0        # Hz, encoder and gyro sampling (the base's feedback packets)
    slip_std: float = 0.01           # relative, per wheel: encoder travel / ground travel - 1
    slip_tau_s: float = 0.5          # s, correlation time of the slip
    gyro_noise: float = 0.03         # deg/s/sqrt(Hz), rate noise density (angle random walk)
    gyro_bias_std: float = 0.05      # deg/s, residual bias, drawn once per robot

    @property
    def is_ideal(self) -> bool:
        """True for the ideal model (executed twist, no drive dynamics)."""
        return self.preset == "ideal"

    @property
    def feedback_period_s(self) -> float:
        """Period of the feedback samples (s)."""
        return 1.0 / self.feedback_hz

    def as_dict(self) -> dict[str, Any]:
        """The preset and, for a Kobuki model, every parameter (for summary.json)."""
        if self.is_ideal:
            return {"preset": "ideal"}
        return dataclasses.asdict(self)


_KOBUKI = SensingSpec(preset="kobuki")
_HARSH = dataclasses.replace(_KOBUKI, preset="kobuki-harsh", motor_tau_s=0.1,
                             slip_std=0.03, gyro_noise=0.09, gyro_bias_std=0.15)

_PRESETS: dict[str, SensingSpec] = {"ideal": SensingSpec(), "kobuki": _KOBUKI,
                                    "kobuki-harsh": _HARSH}

# Parameter name -> lower bound ("gt" strict or "ge") of a Kobuki preset's overrides.
_BOUNDS: dict[str, tuple[str, float]] = {
    "motor_tau_s": ("ge", 0.0), "linear_accel": ("gt", 0.0), "linear_decel": ("gt", 0.0),
    "angular_accel": ("gt", 0.0), "angular_decel": ("gt", 0.0), "feedback_hz": ("gt", 0.0),
    "slip_std": ("ge", 0.0), "slip_tau_s": ("gt", 0.0), "gyro_noise": ("ge", 0.0),
    "gyro_bias_std": ("ge", 0.0),
}

SENSING_PARAMETERS = tuple(_BOUNDS)
"""Names of the parameters a Kobuki preset's table may override."""


def sensing_preset(name: str) -> SensingSpec:
    """The spec of preset ``name`` (ValueError naming the presets otherwise)."""
    if name not in _PRESETS:
        raise ValueError(f"sensing: unknown preset {name!r}; choose one of {', '.join(SENSING_PRESETS)}")
    return _PRESETS[name]


def parse_sensing(value: Any, key: str = "sensing") -> SensingSpec:
    """Validate a ``[sensing]`` table: ``preset`` (required) and optional overrides."""
    t: Mapping[str, Any] = table(value, key)
    check_keys(t, key, ("preset",), SENSING_PARAMETERS)
    name = choice(t["preset"], f"{key}.preset", SENSING_PRESETS)
    spec = _PRESETS[name]
    overrides = {k: v for k, v in t.items() if k != "preset"}
    if spec.is_ideal and overrides:
        fail(f"{key}.{sorted(overrides)[0]}", "the ideal preset takes no parameters")
    values: dict[str, Any] = {}
    for k, v in overrides.items():
        kind, bound = _BOUNDS[k]
        if kind == "gt":
            values[k] = number(v, f"{key}.{k}", gt=bound)
        else:
            values[k] = number(v, f"{key}.{k}", ge=bound)
    if values.get("feedback_hz", spec.feedback_hz) > 1000.0:
        fail(f"{key}.feedback_hz", "must be <= 1000 (the firmware timestamp counts ms)")
    return dataclasses.replace(spec, **values)
