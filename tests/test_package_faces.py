"""The packages' faces: ``__all__`` of swarm, swarm.geometry and swarm.estimation."""

from __future__ import annotations

import importlib
import pkgutil

import pytest

import swarm


def test_swarm_all_names_every_part_of_the_package():
    parts = sorted(m.name for m in pkgutil.iter_modules(swarm.__path__))
    assert sorted(swarm.__all__) == parts


@pytest.mark.parametrize("package", ["swarm.geometry", "swarm.estimation"])
def test_all_names_what_the_package_binds(package):
    mod = importlib.import_module(package)
    assert len(set(mod.__all__)) == len(mod.__all__)
    missing = [n for n in mod.__all__ if not hasattr(mod, n)]
    assert missing == []
    public = {n for n, v in vars(mod).items()
              if not n.startswith("_") and not isinstance(v, type(importlib))}
    assert public - set(mod.__all__) == set()
