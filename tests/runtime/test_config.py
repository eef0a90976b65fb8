"""runtime.config: what the loop, sim and replay build a run from."""

from __future__ import annotations

import numpy as np
import pytest

from asvops.errors import InputError
from asvops.profiles import load_profile
from asvops.runtime.config import make_allocator, make_allocator_aside


def test_the_allocator_built_aside_is_the_one_the_pre_flight_builds():
    profile = load_profile("usna-tank")
    aside = make_allocator_aside(profile)()
    here = make_allocator(profile)
    rng = np.random.default_rng(5)
    for demand in rng.normal(scale=40.0, size=(20, 3)):
        a, b = aside.solve(demand), here.solve(demand)
        assert np.array_equal(a.tau, b.tau) and a.status == b.status


def test_what_building_it_aside_raised_is_raised_to_whoever_waits(monkeypatch):
    from asvops.runtime import config

    def refuse(profile):
        raise InputError("gains.allocation_weights: must be positive")

    monkeypatch.setattr(config, "make_allocator", refuse)
    result = make_allocator_aside(load_profile("usna-tank"))
    with pytest.raises(InputError, match="allocation_weights"):
        result()
