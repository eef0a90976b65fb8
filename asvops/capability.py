"""What a profile keeps after its worst single failure: the "worst-case failure" of a DP class 2 analysis.

A single failure is one thruster, or one motor controller (every thruster wired to it: ``Thruster.controller``,
an index into the profile's AX3500s, whether the loop reaches them directly or through the Rabbit hub). The
numbers come from :func:`asvops.core.thrusters.single_failures`; this room only knows the profile's wiring and
names. The pre-flight compares a plan's peak demand with :func:`failure_cases`; ``asvops profile check`` prints
:func:`single_failure_report`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from asvops.core.thrusters import FailureCase, single_failures, worst_case
from asvops.core.trajectory import Reference, VesselLimits, steady_state_force
from asvops.profiles import Profile

THRUSTER_PREFIX = "thruster "
CONTROLLER_PREFIX = "controller "


def failure_groups(profile: Profile) -> dict[str, tuple[int, ...]]:
    """Failure name → indices of the thrusters it takes out: ``"thruster <name>"`` for each thruster in profile
    order, then ``"controller <id>"`` for each motor controller in id order (its thrusters, in profile order)."""
    groups: dict[str, tuple[int, ...]] = {f"{THRUSTER_PREFIX}{t.name}": (i,) for i, t in enumerate(profile.thrusters)}
    for c in sorted({t.controller for t in profile.thrusters}):
        groups[f"{CONTROLLER_PREFIX}{c}"] = tuple(i for i, t in enumerate(profile.thrusters) if t.controller == c)
    return groups


def failure_cases(profile: Profile) -> tuple[FailureCase, ...]:
    """Every single failure of :func:`failure_groups`, thrusters first, as core :class:`FailureCase` results."""
    return single_failures(profile.B, profile.tau_max, failure_groups(profile))


def _case(profile: Profile, case: FailureCase) -> dict:
    return {
        "name": case.name,
        "lost": [profile.thrusters[i].name for i in case.lost],
        "positive_span": case.positive_span,
        "tau_bar_net": case.tau_bar_net,
        "max_pure": case.max_pure,
    }


def single_failure_report(profile: Profile, cases: tuple[FailureCase, ...] | None = None) -> dict:
    """Plain data: ``thrusters`` and ``controllers`` (one entry per failure: name, lost thruster names,
    positive_span, tau_bar_net, max_pure keyed as ``profile check``'s), ``worst`` (the failure leaving the smallest
    τ̄_net, the first of equals, with its ``kind``) and ``intact_tau_bar_net``. ``cases`` defaults to
    :func:`failure_cases` (pass them to avoid computing them twice)."""
    cases = failure_cases(profile) if cases is None else cases
    worst = worst_case(cases)
    return {
        "thrusters": [_case(profile, c) for c in cases if c.name.startswith(THRUSTER_PREFIX)],
        "controllers": [_case(profile, c) for c in cases if c.name.startswith(CONTROLLER_PREFIX)],
        "worst": {"kind": worst.name.split(" ", 1)[0], **_case(profile, worst)},
        "intact_tau_bar_net": profile.tau_bar_net,
    }


@dataclass(frozen=True)
class RedundancyCheck:
    """A plan against each single motor-controller loss (DP class 2's consequence analysis).

    For each loss, ``excess``: the most the plan's steady-state force τ_ss (27) (along its reference, with the
    planner's drag bound d̄) lies outside what the thrusters left can produce, max over facets of
    n·τ_ss − h(n) in N (Remark 4.10; ≤ 0: inside), or +inf when they no longer positively span R³.
    ``peak_demand`` is the largest |τ_ss| (N and N·m in one norm, as τ̄_net (26) is), for people."""

    peak_demand: float
    cases: tuple[tuple[FailureCase, float], ...]  # (controller loss, excess N)

    @property
    def worst(self) -> tuple[FailureCase, float]:
        return max(self.cases, key=lambda c: c[1])

    @property
    def ok(self) -> bool:
        """The mission could be finished after any single motor-controller loss."""
        return self.worst[1] <= 0.0

    def text(self, profile: Profile) -> str:
        case, excess = self.worst
        names = ", ".join(profile.thrusters[i].name for i in case.lost)
        loss = f"losing {case.name} ({names})"
        if not case.positive_span:
            return (f"{loss} would leave thrusters that do not positively span R³: the mission could not be "
                    "finished after it")
        if excess > 0.0:
            return (f"the plan asks for up to {excess:.1f} N more than is left after {loss} "
                    f"(τ̄_net {case.tau_bar_net:.1f} of {profile.tau_bar_net:.1f} N)")
        return (f"the plan stays within what is left after any single motor-controller loss (closest: {loss}, "
                f"{-excess:.1f} N to spare)")


def _steady_state(profile: Profile, reference: Reference, step_s: float) -> np.ndarray:
    """τ_ss along the legs (a hold asks for no force in still water), every ``step_s`` s and at both ends."""
    times = [np.zeros(1)]
    for t0, leg in zip(reference.start_times, reference.legs):
        times.append(np.linspace(t0, t0 + leg.duration, max(2, int(math.ceil(leg.duration / step_s)) + 1)))
    f = np.array([reference.evaluate(t) for t in np.concatenate(times)])
    return steady_state_force(profile.body, profile.drag_bound, f[:, 0:3], f[:, 3:6], f[:, 6:9])


def redundancy(profile: Profile, reference: Reference, cases: tuple[FailureCase, ...] | None = None,
               step_s: float = 0.02) -> RedundancyCheck:
    """``reference`` (sampled every ``step_s`` s) against every single motor-controller loss of ``profile``."""
    cases = failure_cases(profile) if cases is None else cases
    tau_ss = _steady_state(profile, reference, step_s)
    checked = []
    for case in cases:
        if not case.name.startswith(CONTROLLER_PREFIX):
            continue
        if not case.positive_span:
            checked.append((case, math.inf))
            continue
        left = np.array(profile.tau_max, dtype=float)
        left[list(case.lost)] = 0.0
        limits = VesselLimits(profile.body, profile.drag_bound, profile.B, left, 1.0)
        checked.append((case, float(np.max(limits.margin(tau_ss)))))
    return RedundancyCheck(float(np.max(np.linalg.norm(tau_ss, axis=1))), tuple(checked))
