"""What a profile keeps after its worst single failure: the "worst-case failure" of a DP class 2 analysis.

A single failure is one thruster, or one motor controller (every thruster wired to it: ``Thruster.controller``,
an index into the profile's AX3500s, whether the loop reaches them directly or through the Rabbit hub). The
numbers come from :func:`asvops.core.thrusters.single_failures`; this room only knows the profile's wiring and
names. The pre-flight compares a plan's peak demand with :func:`failure_cases`; ``asvops profile check`` prints
:func:`single_failure_report`.
"""

from __future__ import annotations

from asvops.core.thrusters import FailureCase, single_failures, worst_case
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
