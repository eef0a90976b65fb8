"""The pre-flight's redundancy check: a plan against each single motor-controller loss, its facet test checked
against an independent LP (is there 0 ≤ τ ≤ τ_max' with B τ = w?) on many random demands."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from asvops.capability import failure_groups, redundancy
from asvops.core.trajectory import VesselLimits
from asvops.profiles import load_mission
from asvops.runtime.config import build_run


def attainable_by_lp(B: np.ndarray, tau_max: np.ndarray, w: np.ndarray) -> bool:
    res = linprog(np.zeros(B.shape[1]), A_eq=B, b_eq=w, bounds=list(zip(np.zeros_like(tau_max), tau_max)),
                  method="highs")
    return res.status == 0


@pytest.mark.parametrize("mission", ["mill-creek", "tank-setpoint", "paper-sim-move"])
def test_the_facet_test_of_each_controller_loss_agrees_with_an_lp(mission):
    m = load_mission(mission)
    profile = m.profile()
    rng = np.random.default_rng(7)
    for name, lost in failure_groups(profile).items():
        if not name.startswith("controller "):
            continue
        left = np.array(profile.tau_max, dtype=float)
        left[list(lost)] = 0.0
        try:
            limits = VesselLimits(profile.body, profile.drag_bound, profile.B, left, 1.0)
        except Exception:  # no longer spanning: nothing to compare
            continue
        scale = float(np.max(np.abs(profile.B) @ left))
        demands = rng.normal(size=(300, 3)) * scale * rng.uniform(0.05, 1.0, (300, 1))
        margins = limits.margin(demands)
        for w, margin in zip(demands, margins):
            if abs(margin) < 1e-6 * scale:
                continue  # on the boundary: either answer is right
            assert (margin <= 0) == attainable_by_lp(profile.B, left, w), (name, w, margin)


def test_shipped_missions_are_not_redundant_and_say_why():
    for mission in ("mill-creek", "tank-setpoint", "paper-sim-move"):
        m = load_mission(mission)
        profile = m.profile()
        params, _ = build_run(profile, m, np.array([m.start[0], m.start[1], np.radians(m.start[2])]))
        check = redundancy(profile, params.reference)
        assert not check.ok
        assert [c.name for c, _ in check.cases] == ["controller 0", "controller 1", "controller 2"]
        assert check.worst[0].name == "controller 0" and check.worst[1] == np.inf  # the bow pair: span lost
        assert "do not positively span R³" in check.text(profile)


def test_a_plan_within_a_reduced_capability_is_ok_and_one_beyond_it_is_not():
    m = load_mission("tank-setpoint")
    profile = m.profile()
    params, _ = build_run(profile, m, np.array([m.start[0], m.start[1], np.radians(m.start[2])]))
    check = redundancy(profile, params.reference)
    (c1, excess), = [(c, e) for c, e in check.cases if c.name == "controller 1"]
    assert excess < 0  # losing the middle pair leaves enough for the tank's slow set-point move
    # the same check by LP at the steady-state forces the check sampled: each attainable without P3, P4
    from asvops.capability import _steady_state
    left = np.array(profile.tau_max, dtype=float)
    left[list(c1.lost)] = 0.0
    tau = _steady_state(profile, params.reference, 0.5)
    assert all(attainable_by_lp(profile.B, left, w) for w in tau)
