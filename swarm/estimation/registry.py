"""Estimators by name, for configuration and command-line flags (`--estimator hnn|base|explicit|wls`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, Protocol, TypeAlias

from ..arrays import FloatArray
from .explicit import ExplicitHnnEstimator, ExplicitHnnParams
from .gradient import GradientEstimator, GradientParams
from .hnn import HnnEstimator, HnnParams
from .model import Measurement
from .windowed import WindowedEstimator, WindowedParams


class Estimator(Protocol):
    """What every estimator offers: pure steps over an immutable state."""

    @property
    def name(self) -> str: ...  # read-only: the estimators are frozen dataclasses

    def initial_state(self) -> Any: ...

    def step(self, state: Any, measurement: Measurement, dt: float) -> Any: ...

    def theta(self, state: Any) -> FloatArray: ...

    def gain(self, state: Any) -> FloatArray: ...


#: The parameters of one estimator (ExplicitHnnParams is an HnnParams).
EstimatorParams: TypeAlias = HnnParams | GradientParams | WindowedParams

_REGISTRY: dict[str, tuple[Callable[[Any], Estimator], type[EstimatorParams]]] = {
    "hnn": (HnnEstimator, HnnParams),
    "base": (GradientEstimator, GradientParams),
    "explicit": (ExplicitHnnEstimator, ExplicitHnnParams),
    "wls": (WindowedEstimator, WindowedParams),
}

ESTIMATOR_NAMES: tuple[str, ...] = tuple(_REGISTRY)


def make_estimator(name: str, params: EstimatorParams | Mapping[str, Any] | None = None) -> Estimator:
    """Estimator called `name` ("hnn", "base", "explicit" or "wls") with `params`.

    params: None for the defaults, an instance of the matching parameter class (HnnParams,
    GradientParams, ExplicitHnnParams, WindowedParams), or a mapping of field overrides such as {"alpha": 6000}.
    """
    if name not in _REGISTRY:
        raise ValueError(f"name: unknown estimator {name!r}; choose one of {', '.join(ESTIMATOR_NAMES)}")
    cls, params_cls = _REGISTRY[name]
    if params is None:
        return cls(params_cls())
    if isinstance(params, Mapping):
        fields = {f.name for f in dataclasses.fields(params_cls)}
        unknown = sorted(set(params) - fields)
        if unknown:
            raise ValueError(f"params: unknown field(s) {unknown} for {name!r}; known: {sorted(fields)}")
        return cls(params_cls(**params))
    if type(params) is not params_cls:
        raise ValueError(f"params: expected {params_cls.__name__} for {name!r}, got {type(params).__name__}")
    return cls(params)
