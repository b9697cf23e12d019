"""The objects a scenario describes: its workspace, its density and the agents' parameters (pure).

The lockstep world, the world process and every robot's agent build them here, so all three run
the same mission from the same file.
"""

from __future__ import annotations

import math

import numpy as np

from swarm.agent import AgentParams
from swarm.config import DEFAULT_ESTIMATOR
from swarm.control import ControlParams
from swarm.estimation.windowed import HOLD_LAGS
from swarm.geometry import GaussianMixture, RasterDensity, Workspace
from swarm.mission.scenario import (
    GaussianMixtureSpec,
    RasterDensitySpec,
    SafetySpec,
    Scenario,
    UniformDensitySpec,
)
from swarm.mission.sensing import SensingSpec
from swarm.safety import SafetyParams
from swarm.weights import WeightParams


def workspace_of(sc: Scenario) -> Workspace:
    """The scenario's workspace polygon, with its obstacles (``[[workspace.obstacles]]`` and the
    map's) as holes."""
    if not sc.obstacles and sc.map is None:
        return Workspace(sc.polygon_array())
    return Workspace(sc.polygon_array(), sc.obstacle_polygons())


def density_of(sc: Scenario) -> GaussianMixture | RasterDensity | None:
    """The scenario's density as a ``swarm.geometry`` density (None for uniform).

    Scenario Gaussian weights are peak heights (phi = baseline + sum w exp(-d^2 / 2 s^2)); the
    geometry's are masses of normalised Gaussians, hence the factor 2 pi s^2.
    """
    spec = sc.density
    if isinstance(spec, UniformDensitySpec):
        return None
    if isinstance(spec, GaussianMixtureSpec):
        return GaussianMixture(spec.means, spec.sigmas,
                               np.asarray(spec.weights) * 2.0 * np.pi * np.asarray(spec.sigmas) ** 2,
                               spec.baseline)
    if isinstance(spec, RasterDensitySpec):
        return RasterDensity(spec.values, spec.bounds)
    raise ValueError(f"density.kind: unknown kind {spec.kind!r}")


def drive_lag_s(sensing: SensingSpec) -> float:
    """The lag (s) between a command and the twist the robot measures, as the "wls" estimator
    models it: the motor's time constant plus the mean age of the latest feedback packet's
    window (half a packet period for the window's centre, half for the packet's phase against
    the control clock); 0 for ideal sensing."""
    if sensing.is_ideal:
        return 0.0
    return sensing.motor_tau_s + sensing.feedback_period_s


ENCODER_TICKS_PER_M = 11724.41658
"""The Kobuki's encoder resolution (ticks/m; bridge.kobuki.kinematics.TICKS_PER_M, not imported:
the swarm side does not depend on the bridge)."""


def velocity_noise(sensing: SensingSpec) -> float:
    """Standard deviation (m/s) of the measured forward speed from encoder quantisation: each
    wheel's count over one feedback period is a difference of two floors (triangular error, std
    1 / sqrt(6) tick), v the mean of two wheels: 1 / (ticks_per_m x period x sqrt(12))."""
    return 1.0 / (ENCODER_TICKS_PER_M * sensing.feedback_period_s * math.sqrt(12.0))


def agent_params_of(sc: Scenario, estimator: str = DEFAULT_ESTIMATOR, weight_law: str = "paper"
                    ) -> AgentParams:
    """Agent parameters from the scenario's [params] table (paper section 5 names)."""
    pr = sc.params
    kp = pr.kp if pr.kp[0] != pr.kp[1] else pr.kp[0]
    control = ControlParams(kp=kp, l=pr.l, r_robot=pr.r_robot, v_max=pr.v_max,
                            omega_max=pr.omega_max)
    est = {"alpha": pr.alpha, "beta": pr.beta} if estimator in ("hnn", "explicit") else None
    if estimator == "wls" and not sc.sensing.is_ideal:
        lag = drive_lag_s(sc.sensing)
        # the lag fit: the lag is known to within about one feedback period (the packet's phase
        # against the control clock; the motor's time constant is assumed)
        est = {"lag_s": lag, "hold_s": HOLD_LAGS * lag,
               "lag_spread_s": sc.sensing.feedback_period_s,
               "velocity_noise": velocity_noise(sc.sensing)}
    return AgentParams(control=control, weights=WeightParams(k_w=pr.k_w, law=weight_law),
                       estimator=estimator, estimator_params=est, period_s=sc.dt,
                       neighbour_timeout_s=max(1.0, 5 * sc.dt),
                       safety=safety_params_of(sc.safety), cells=sc.cells)


def safety_params_of(spec: SafetySpec) -> SafetyParams:
    """The agent's barrier-filter settings of a ``[safety]`` table."""
    return SafetyParams(enabled=spec.enabled, gain=spec.gain, margin=spec.margin,
                        accel=spec.accel)
