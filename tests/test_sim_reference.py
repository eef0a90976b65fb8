"""``sim`` gives the same results as before the performance work on the step and the plant (issue 15): every
shipped mission, at the profile's rate and at 100 Hz, with adaptation from zero and with field noise, current
and thruster lag, against values recorded at commit bf04830 (tests/data/sim-reference.npz: every tenth cycle
and the last; ``python3 tests/test_sim_reference.py --record`` wrote it, and must not be run again to make a
change pass)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from asvops.profiles import load_mission
from asvops.sim import SimOptions, simulate

REFERENCE = Path(__file__).parent / "data" / "sim-reference.npz"
FIELD = {"gps_noise_m": 1.0, "gps_rate_hz": 1.0, "compass_noise_deg": 0.5, "compass_rate_hz": 10.0,
         "current_ned": (0.1, 0.05), "thruster_lag_s": 0.2, "seed": 0}
CASES = {
    "paper-sim-move": ("paper-sim-move", {}),
    "paper-sim-move-100hz": ("paper-sim-move", {"rate_hz": 100.0}),
    "tank-setpoint": ("tank-setpoint", {}),
    "tank-setpoint-adapting": ("tank-setpoint", {"truth_drag": 2.0, "d_hat0": "zero"}),
    "mill-creek": ("mill-creek", {}),
    "mill-creek-field": ("mill-creek", FIELD),
}
FIELDS = ("t", "pose", "tau", "d_hat", "estimate")


def run(key: str):
    name, kw = CASES[key]
    mission = load_mission(name)
    profile = mission.profile()
    if "truth_drag" in kw:  # a multiple of the profile's drag
        kw = dict(kw, truth_drag=kw["truth_drag"] * np.asarray(profile.drag, dtype=float))
    return simulate(profile, mission, SimOptions(**kw))


@pytest.mark.parametrize("key", CASES)
def test_sim_is_unchanged(key):
    ref = np.load(REFERENCE)
    result = run(key)
    assert len(result.t) == int(ref[f"{key}/n"])
    rows = ref[f"{key}/rows"]
    for f in FIELDS:
        got, want = np.asarray(getattr(result, f))[rows], ref[f"{key}/{f}"]
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9, equal_nan=True, err_msg=f"{key}: {f}")


def record() -> None:
    out = {}
    for key in CASES:
        r = run(key)
        rows = np.unique(np.r_[np.arange(0, len(r.t), 10), len(r.t) - 1])
        out[f"{key}/rows"], out[f"{key}/n"] = rows, np.array(len(r.t))
        for f in FIELDS:
            out[f"{key}/{f}"] = np.asarray(getattr(r, f))[rows]
    np.savez_compressed(REFERENCE, **out)


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    record()
