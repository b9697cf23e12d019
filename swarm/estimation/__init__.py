"""Online estimation of a robot's actuation gain from its own motion (paper section 3.2).

"hnn": the paper's Hopfield network, stepped by its exact flow; "explicit": the authors' explicit
trapezoidal step, for comparison; "base": a projected gradient law on the same model; "wls":
our windowed least squares on the lagged command, for measured (noisy, lagged) twists.
"""

from .explicit import ExplicitHnnEstimator, ExplicitHnnParams, ExplicitHnnState
from .gradient import GradientEstimator, GradientParams, GradientState
from .hnn import HnnEstimator, HnnParams, HnnState
from .model import Measurement, gain_from_theta, measurement_from_centroid, measurement_from_command
from .neuron import neuron_flow
from .registry import ESTIMATOR_NAMES, Estimator, make_estimator
from .windowed import WindowedEstimator, WindowedParams, WindowedState

__all__ = [
    "ESTIMATOR_NAMES",
    "Estimator",
    "ExplicitHnnEstimator",
    "ExplicitHnnParams",
    "ExplicitHnnState",
    "GradientEstimator",
    "GradientParams",
    "GradientState",
    "HnnEstimator",
    "HnnParams",
    "HnnState",
    "Measurement",
    "WindowedEstimator",
    "WindowedParams",
    "WindowedState",
    "gain_from_theta",
    "make_estimator",
    "measurement_from_centroid",
    "measurement_from_command",
    "neuron_flow",
]
