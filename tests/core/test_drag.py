"""Drag fitting: tow-tank fits checked against independent solvers and their own error bars; identification
from simulated runs of a truth vessel whose drag is known."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import curve_fit, lsq_linear
from scipy.signal import savgol_coeffs

from asvops.core import drag as D
from asvops.core.drag import (
    FIXED,
    IDENTIFIED,
    NOT_EXCITED,
    fit_free_quadratic,
    fit_physical,
    fit_tow_tank,
    identify_drag,
)
from asvops.core.model import DRAG_NAMES, RigidBody
from asvops.core.plant import PlantParams, initial_state
from asvops.core.plant import step as plant_step
from asvops.errors import InputError, ShapeError

PAPER = (27.0, -4.2, 0.57)  # Fig. 14: D(u) = 27u² − 4.2u + 0.57 N on 0 ≤ u ≤ 1.6 m/s


def paper_data(rng, n=25, sigma=0.5):
    u = np.sort(rng.uniform(0.05, 1.6, n))
    a, b, c = PAPER
    return u, a * u * u + b * u + c + rng.normal(0.0, sigma, n)


# ------------------------------------------------------------------------------------------------ tow tank


def test_free_fit_covers_the_truth_as_often_as_its_standard_errors_say():
    rng = np.random.default_rng(2024)
    trials, within1, within3 = 400, np.zeros(3), np.zeros(3)
    for _ in range(trials):
        fit = fit_free_quadratic(*paper_data(rng))
        z = np.abs(np.array([fit.a, fit.b, fit.c]) - PAPER) / np.array([fit.se_a, fit.se_b, fit.se_c])
        within1 += z < 1.0
        within3 += z < 3.0
    # t with 22 degrees of freedom: P(|t| < 1) = 0.67, P(|t| < 3) = 0.993; ±3 binomial σ for 400 trials
    assert np.all((within1 / trials > 0.60) & (within1 / trials < 0.75)), within1 / trials
    assert np.all(within3 / trials >= 0.95), within3 / trials


def test_free_fit_matches_polyfit_and_curve_fit_covariance():
    rng = np.random.default_rng(7)
    for _ in range(30):
        n = int(rng.integers(5, 60))
        u = rng.uniform(0.0, rng.uniform(0.3, 4.0), n)
        noise = rng.normal(0, rng.uniform(0.01, 3), n)
        x = rng.normal(0, 30) * u * u + rng.normal(0, 10) * u + rng.normal(0, 2) + noise
        fit = fit_free_quadratic(u, x)
        coef, unscaled = np.polyfit(u, x, 2, cov="unscaled")
        assert np.allclose([fit.a, fit.b, fit.c], coef, rtol=1e-7, atol=1e-9)
        resid = x - np.polyval(coef, u)
        closed = unscaled * (resid @ resid) / (n - 3)  # σ̂²(XᵀX)⁻¹
        assert np.allclose(fit.cov, closed, rtol=1e-6, atol=1e-12)
        _, pcov = curve_fit(lambda s, a, b, c: a * s * s + b * s + c, u, x, p0=coef)
        assert np.allclose([fit.se_a, fit.se_b, fit.se_c], np.sqrt(np.diag(pcov)), rtol=1e-5)
        assert fit.rms == pytest.approx(math.sqrt(np.mean(resid**2)), rel=1e-7)
        assert fit.r2 == pytest.approx(1 - (resid @ resid) / np.sum((x - x.mean()) ** 2), rel=1e-9)


def test_physical_fit_matches_bounded_least_squares_and_keeps_its_signs():
    rng = np.random.default_rng(11)
    hit_bound = 0
    for _ in range(200):
        n = int(rng.integers(4, 50))
        u = rng.uniform(-2.0, 2.0, n)  # both directions: the mirrored fit must equal the unmirrored one
        lin, quad = rng.normal(0, 5), rng.normal(0, 10)
        x = lin * u + quad * np.abs(u) * u + rng.normal(0, rng.uniform(0.01, 5), n)
        fit = fit_physical(u, x)
        ref = lsq_linear(np.column_stack((u, np.abs(u) * u)), x, bounds=(0.0, np.inf), method="bvls", tol=1e-14)
        assert fit.linear >= 0.0 and fit.quadratic >= 0.0
        assert np.allclose([fit.linear, fit.quadratic], ref.x, rtol=1e-6, atol=1e-9)
        assert fit.linear_at_bound == (fit.linear == 0.0) and fit.quadratic_at_bound == (fit.quadratic == 0.0)
        hit_bound += fit.linear_at_bound or fit.quadratic_at_bound
    assert 20 < hit_bound < 180  # the random cases exercise both the bound and the interior


def test_physical_standard_errors_are_those_of_the_free_coefficients():
    rng = np.random.default_rng(5)
    u = rng.uniform(0.1, 1.5, 40)
    x = 3.0 * u + 20.0 * u * u + rng.normal(0, 0.3, 40)
    fit = fit_physical(u, x)
    assert not (fit.linear_at_bound or fit.quadratic_at_bound)
    _, pcov = curve_fit(lambda s, p, q: p * s + q * s * s, u, x, p0=(1.0, 1.0))
    assert [fit.se_linear, fit.se_quadratic] == pytest.approx(np.sqrt(np.diag(pcov)), rel=1e-5)
    # the paper's curve asks for a negative linear term: X_u sits at 0, X_uu is then a one-column fit
    a, b, c = PAPER
    u = np.linspace(0.0, 1.6, 33)
    x = a * u * u + b * u + c + rng.normal(0, 0.2, 33)
    fit = fit_physical(u, x)
    assert fit.linear == 0.0 and fit.linear_at_bound and math.isnan(fit.se_linear)
    q = (u * u) @ x / ((u * u) @ (u * u))
    resid = x - q * u * u
    assert fit.quadratic == pytest.approx(q, rel=1e-9)
    assert fit.se_quadratic == pytest.approx(math.sqrt(resid @ resid / (33 - 1) / ((u * u) @ (u * u))), rel=1e-9)


def test_yaw_has_no_quadratic_term():
    rng = np.random.default_rng(3)
    r = rng.uniform(-0.8, 0.8, 30)
    moment = 4.0 * r + 9.0 * np.abs(r) * r + rng.normal(0, 0.05, 30)
    fit = fit_tow_tank(r, moment, quadratic=False)
    p = fit.physical
    assert p.fixed_quadratic and p.quadratic == 0.0 and not p.quadratic_at_bound and math.isnan(p.se_quadratic)
    assert p.linear == pytest.approx(max(0.0, r @ moment / (r @ r)), rel=1e-9)


def test_negative_speeds_are_mirrored_for_the_free_fit():
    rng = np.random.default_rng(9)
    u, x = paper_data(rng)
    flip = rng.random(u.size) < 0.4
    fit = fit_tow_tank(np.where(flip, -u, u), np.where(flip, -x, x))
    assert np.array_equal(fit.mirrored, flip) and np.all(fit.speed >= 0)
    direct = fit_free_quadratic(u, x)
    assert (fit.free.a, fit.free.b, fit.free.c) == pytest.approx((direct.a, direct.b, direct.c), rel=1e-9)


@pytest.mark.parametrize("speed, force, message", [
    ([0.1, 0.5, 1.0], [1, 2, 3], "3 data points for 3 parameters"),
    ([0.7] * 6, [1, 2, 3, 4, 5, 6], "every speed is 0.7"),
    ([0.5, -0.5, 1.0, -1.0, 0.5], [1, -1, 2, -2, 1], "only 2 distinct speeds"),
    ([0.1, 0.2, np.nan, 0.4], [1, 2, 3, 4], "NaN"),
])
def test_tow_tank_refuses_data_it_cannot_fit(speed, force, message):
    with pytest.raises(InputError, match=message):
        fit_tow_tank(speed, force)


def test_tow_tank_shapes_are_checked():
    with pytest.raises(ShapeError, match="force"):
        fit_tow_tank([0.1, 0.2, 0.3, 0.4], [1, 2, 3])


# ------------------------------------------------------------------------------------------------ field runs


def test_the_kernel_of_the_derivative_filter_reproduces_it():
    # Σ c_j x(t_j) = ∫ K ẋ: check with a signal whose derivative is known, against the filter itself
    for w, order, dt in ((5, 2, 0.1), (21, 3, 0.1), (15, 4, 0.7)):
        c = savgol_coeffs(w, order, deriv=1, delta=dt, use="dot")
        q, h = D._kernel_weights(c, dt)
        t0 = 0.37
        nodes = t0 + dt * (np.arange(w - 1)[:, None] + D._GAUSS_S[None, :])
        x = lambda t: np.sin(3.0 * t) + t**3
        x_dot = lambda t: 3.0 * np.cos(3.0 * t) + 3.0 * t**2
        assert c @ x(t0 + dt * np.arange(w)) == pytest.approx(np.sum(q * x_dot(nodes)), rel=1e-6, abs=1e-9)
        assert q.sum() == pytest.approx(1.0) and h.sum() == pytest.approx(1.0)


def test_newey_west_matches_its_definition():
    rng = np.random.default_rng(1)
    X, e = rng.normal(size=(40, 3)), rng.normal(size=40)
    seg = np.repeat([0, 1], [25, 15])
    L = 4
    S = np.zeros((3, 3))
    for i in range(40):
        for j in range(40):
            lag = abs(i - j)
            if lag <= L and seg[i] == seg[j]:
                S += (1 - lag / (L + 1)) * np.outer(X[i] * e[i], X[j] * e[j])
    inv = np.linalg.inv(X.T @ X)
    assert np.allclose(D._newey_west(X, e, seg, L), inv @ S @ inv)


def run_plant(body, d, B, tau_max, commands, dt, lag_s):
    """Drive the truth plant with a command per period; the pose and ν at the start of each period."""
    plant = PlantParams(body, np.asarray(d, float), B, tau_max, lag_s=lag_s)
    s = initial_state(plant, (0.0, 0.0, 0.0))
    pose, nu = [], []
    for tau in commands:
        pose.append(s.p.copy())
        nu.append(s.nu.copy())
        s = plant_step(plant, s, tau, dt)
    return np.array(pose), np.array(nu)


BODY = RigidBody(19.0, 35.2, 0.0, 4.2)
TRUTH = np.array([4.0, 10.0, 0.0, 0.0, 1.0, 2.0, 6.0, 0.0, 0.0, 0.0])  # X_u, Y_v, N_r, X_uu, Y_vv nonzero
PLUS_MINUS = np.hstack((np.eye(3), -np.eye(3)))  # thrusters pushing each way on each axis: any net force


def test_commands_that_change_every_period_are_matched_exactly():
    # the demand jumps each period (noise in the loop makes it do so): the velocity kinks, and only a force
    # put through the same kernel as ν̇ balances the equation
    rng = np.random.default_rng(4)
    n, dt = 2500, 0.1
    t = np.arange(n) * dt
    smooth = np.column_stack((25 * np.sin(0.05 * t), 20 * np.sin(0.037 * t + 1), 1.5 * np.sin(0.07 * t)))
    net = smooth + rng.normal(0, 1, (n, 3)) * (8.0, 8.0, 0.5)
    commands = np.hstack((np.maximum(net, 0), np.maximum(-net, 0)))
    _, nu = run_plant(BODY, TRUTH, PLUS_MINUS, np.full(6, 1e6), commands, dt, lag_s=0.3)
    ident = identify_drag(t, commands @ PLUS_MINUS.T, BODY, nu=nu, lag_s=0.3)
    for j in np.flatnonzero(TRUTH):
        assert ident.status[j] == IDENTIFIED, (DRAG_NAMES[j], ident.why(j))
        assert ident.d[j] == pytest.approx(TRUTH[j], rel=0.03), DRAG_NAMES[j]
    assert all(ident.status[j] != IDENTIFIED for j in np.flatnonzero(TRUTH == 0))
    # the same data read as if thrust followed the command at once: the equation no longer balances
    wrong = identify_drag(t, commands @ PLUS_MINUS.T, BODY, nu=nu, lag_s=0.0)
    assert np.all(wrong.rms_residual > 5 * ident.rms_residual)


def test_an_axis_the_run_never_moves_is_not_excited():
    n, dt = 1500, 0.1
    t = np.arange(n) * dt
    surge = 20 * np.sin(0.06 * t) + 8 * np.sin(0.23 * t)
    net = np.column_stack((surge, np.zeros(n), np.zeros(n)))
    commands = np.hstack((np.maximum(net, 0), np.maximum(-net, 0)))
    pose, _ = run_plant(BODY, TRUTH, PLUS_MINUS, np.full(6, 1e6), commands, dt, lag_s=0.0)
    ident = identify_drag(t, commands @ PLUS_MINUS.T, BODY, pose=pose)
    assert ident.status[0] == ident.status[5] == IDENTIFIED  # X_u, X_uu
    assert ident.d[[0, 5]] == pytest.approx(TRUTH[[0, 5]], rel=0.02)
    for j in (1, 2, 3, 4, 6, 7, 8, 9):
        assert ident.status[j] == NOT_EXCITED and math.isnan(ident.d[j]), DRAG_NAMES[j]
    assert ident.axis_identified("surge") and not ident.axis_identified("sway")
    assert "not excited" in ident.why(1)
    # fitting a subset holds the rest at 0
    sub = identify_drag(t, commands @ PLUS_MINUS.T, BODY, pose=pose, coefficients=["X_u"])
    assert sub.status[0] != FIXED and all(sub.status[j] == FIXED for j in range(1, 10))
    assert sub.d[0] > TRUTH[0]  # X_u alone absorbs the quadratic drag


@pytest.fixture(scope="module")
def simulated_run():
    """A closed-loop run of the simulation vessel against a truth with quadratic drag, with thruster lag: three
    legs that move it in surge, sway and yaw."""
    from asvops.profiles import Waypoint, load_mission
    from asvops.sim import SimOptions, simulate

    mission = load_mission("paper-sim-move")
    mission = dataclasses.replace(mission, waypoints=(
        Waypoint(90.0, 10.0, north_m=30.0, east_m=-30.0), Waypoint(-90.0, 10.0, north_m=0.0, east_m=-20.0),
        Waypoint(90.0, 30.0, north_m=20.0, east_m=10.0)))
    profile = mission.profile()
    truth = profile.drag.copy()
    truth[[DRAG_NAMES.index("X_uu"), DRAG_NAMES.index("Y_vv")]] = (2.0, 6.0)
    options = SimOptions(truth_drag=truth, thruster_lag_s=0.2, gps_noise_m=0.005, compass_noise_deg=0.05, seed=1)
    return profile, truth, simulate(profile, mission, options)


@pytest.mark.parametrize("track", ["truth", "estimate"])
def test_identification_from_a_simulated_run_recovers_the_excited_coefficients(simulated_run, track):
    profile, truth, result = simulated_run
    pose = result.pose if track == "truth" else result.estimate
    ok = np.all(np.isfinite(pose), axis=1) & ~result.hold
    ident = identify_drag(result.t, result.tau @ profile.B.T, profile.body, pose=np.where(ok[:, None], pose, 0.0),
                          use=ok, lag_s=0.2)
    for name in ("X_u", "Y_v", "X_uu", "Y_vv"):  # what the three legs excite
        assert ident.status[DRAG_NAMES.index(name)] == IDENTIFIED, (name, ident.why(DRAG_NAMES.index(name)))
    for j in range(10):
        if ident.status[j] == IDENTIFIED:
            assert truth[j] > 0, f"{DRAG_NAMES[j]} identified at {ident.d[j]} but its truth is 0"
            assert ident.d[j] == pytest.approx(truth[j], rel=0.10), DRAG_NAMES[j]
    assert ident.n_samples > 0.9 * len(result.t)


def test_identify_checks_its_arguments():
    t = np.arange(100) * 0.1
    tau, pose = np.zeros((100, 3)), np.zeros((100, 3))
    with pytest.raises(InputError, match="exactly one of pose or nu"):
        identify_drag(t, tau, BODY, pose=pose, nu=pose)
    with pytest.raises(ShapeError, match="tau_net"):
        identify_drag(t, tau[:, :2], BODY, pose=pose)
    with pytest.raises(ShapeError, match="use"):
        identify_drag(t, tau, BODY, pose=pose, use=np.ones(99, bool))
    with pytest.raises(InputError, match="strictly increasing"):
        identify_drag(t[::-1], tau, BODY, pose=pose)
    with pytest.raises(InputError, match="coefficients"):
        identify_drag(t, tau, BODY, pose=pose, coefficients=["X_q"])
    with pytest.raises(InputError, match="no stretch of at least"):
        identify_drag(t, tau, BODY, pose=pose, window_s=6.0)
    with pytest.raises(InputError, match="NaN"):
        identify_drag(t, tau, BODY, pose=np.full((100, 3), np.nan))


# ------------------------------------------------------------------------------------------------ measurements
# A run of the truth plant driven by smooth random demands in surge, sway and yaw, seen through a GPS and a
# compass: fixes of the pose at ``fix_hz`` with white noise, headings at 10 Hz with white noise.


@pytest.fixture(scope="module")
def measured_run():
    return make_measured_run()


def make_measured_run():
    """Smooth random demands in surge and sway, and a heading hold (a PD law on ψ, as a controller would keep
    the hull from spinning up under its Munk moment) around a slowly wandering heading."""
    rng = np.random.default_rng(21)
    n, dt = 4000, 0.1
    t = np.arange(n) * dt
    demand = np.zeros((n, 3))
    for k, amp in enumerate((8.0, 8.0, 1.0)):
        for _ in range(4):
            f, ph = rng.uniform(0.01, 0.08), rng.uniform(0, 2 * np.pi)
            demand[:, k] += amp / 2 * np.sin(2 * np.pi * f * t + ph)
    plant = PlantParams(BODY, TRUTH, PLUS_MINUS, np.full(6, 1e6), lag_s=0.2)
    s = initial_state(plant, (0.0, 0.0, 0.0))
    pose, nu, net = [], [], []
    for k in range(n):
        pose.append(s.p.copy())
        nu.append(s.nu.copy())
        cmd = demand[k].copy()
        cmd[2] += -20.0 * (s.p[2] - 0.5 * demand[k, 2]) - 10.0 * s.nu[2]
        net.append(cmd)
        s = plant_step(plant, s, np.concatenate((np.maximum(cmd, 0), np.maximum(-cmd, 0))), dt)
    return t, np.array(net), np.array(pose), np.array(nu)


def sensors(measured_run, fix_every: int, sigma_fix: float, sigma_heading: float, seed: int = 0):
    t, _, pose, _ = measured_run
    rng = np.random.default_rng(seed)
    fix_t = t[::fix_every]
    fix_ne = pose[::fix_every, :2] + rng.normal(0, sigma_fix, (fix_t.size, 2))
    heading = (pose[:, 2] + rng.normal(0, sigma_heading, t.size) + np.pi) % (2 * np.pi) - np.pi  # as a compass says
    return fix_t, fix_ne, t, heading


@pytest.mark.parametrize("sigma_fix, fix_every", [(0.5, 10), (1.0, 10), (3.0, 10), (0.05, 1)])
def test_smooth_track_estimates_the_noise_it_was_given(measured_run, sigma_fix, fix_every):
    """The noise of one fix and one heading comes back from the smoothers' residuals within 10 % low to 25 %
    high (it errs high: motion the smoother cannot follow counts as noise), and another draw of that noise
    moves ν by the σ_ν the track reports (the propagation through the smoothers is exact)."""
    sigma_heading = math.radians(0.2)
    t = measured_run[0]
    track = D.smooth_track(t, *sensors(measured_run, fix_every, sigma_fix, sigma_heading))
    assert 0.9 * sigma_fix <= track.sigma_position_m <= 1.25 * sigma_fix
    assert 0.9 * sigma_heading <= track.sigma_heading_rad <= 1.25 * sigma_heading
    ok = track.ok
    assert ok.mean() > 0.95 and np.all(track.nu[~ok] == 0.0)
    assert track.noise.sigma_nu[0] == track.noise.sigma_nu[1] > 0
    spread = np.sqrt(np.mean([(track.noise.draw(np.random.default_rng(k))[ok] - track.nu[ok]) ** 2
                              for k in range(4)], axis=(0, 1)))
    assert np.allclose(spread, track.noise.sigma_nu, rtol=0.25), (spread, track.noise.sigma_nu)
    assert track.position_window_s >= (5.0 if fix_every == 10 else 0.5)  # noisier fixes: longer windows


def test_smooth_track_of_clean_measurements_follows_the_truth(measured_run):
    t, _, _, nu_true = measured_run
    track = D.smooth_track(t, *sensors(measured_run, 1, 0.0, 0.0))
    ok = track.ok
    err = np.sqrt(np.mean((track.nu[ok] - nu_true[ok]) ** 2, axis=0))
    assert np.all(err < [0.005, 0.005, 0.005]), err
    assert track.sigma_position_m < 1e-3 and track.sigma_heading_rad < 1e-4


def test_fit_from_clean_measurements_recovers_the_truth(measured_run):
    """Fixes and headings at 10 Hz without noise: every excited coefficient is identified within 5 % of the
    truth, none with a truth of 0 is identified away from 0, and nothing is negative."""
    t, tau_net, _, _ = measured_run
    track = D.smooth_track(t, *sensors(measured_run, 1, 0.0, 0.0))
    ident = identify_drag(t, tau_net, BODY, nu=track.nu, use=track.ok, lag_s=0.2, noise=track.noise)
    for j in np.flatnonzero(TRUTH):
        assert ident.status[j] == IDENTIFIED, (DRAG_NAMES[j], ident.why(j))
        assert ident.d[j] == pytest.approx(TRUTH[j], rel=0.05), DRAG_NAMES[j]
    for j in np.flatnonzero(TRUTH == 0):
        assert ident.status[j] != IDENTIFIED or abs(ident.d[j]) < 0.05 * TRUTH.max(), (DRAG_NAMES[j], ident.why(j))
    assert np.all(ident.d >= 0.0)


@pytest.mark.parametrize("seed", range(6))
def test_a_fit_never_reports_a_negative_drag_coefficient(measured_run, seed):
    """Whatever the noise does to the unconstrained least squares, the result is >= 0: a coefficient the data
    would make negative sits at its bound 0, says so, and has no standard error."""
    t, tau_net, _, _ = measured_run
    rng = np.random.default_rng(seed)
    sigma = float(rng.uniform(0.2, 3.0))
    track = D.smooth_track(t, *sensors(measured_run, 10, sigma, math.radians(0.5), seed=seed))
    ident = identify_drag(t, tau_net, BODY, nu=track.nu, use=track.ok, lag_s=0.2, noise=track.noise,
                          noise_trials=4, seed=seed)
    est = ~np.isnan(ident.d)
    assert np.all(ident.d[est] >= 0.0)
    assert any(ident.d_free[est] < 0)  # the unconstrained fit does go negative here
    for j in np.flatnonzero(est):
        assert (ident.status[j] == D.AT_BOUND) == (ident.d[j] == 0.0), (DRAG_NAMES[j], ident.d[j], ident.status[j])
        if ident.status[j] == D.AT_BOUND:
            assert math.isnan(ident.se[j]) and "bound 0" in ident.why(j) and ident.cause[j] is not None


def test_heavy_noise_is_named_as_what_limits_the_fit(measured_run):
    """1 Hz fixes with 3 m of noise: no translational coefficient is identified, and the reason given is the
    noise, not the excitation (the same run with clean fixes identifies them all)."""
    t, tau_net, _, _ = measured_run
    track = D.smooth_track(t, *sensors(measured_run, 10, 3.0, math.radians(0.1)))
    assert 2.7 < track.sigma_position_m < 3.75
    ident = identify_drag(t, tau_net, BODY, nu=track.nu, use=track.ok, lag_s=0.2, window_s=track.position_window_s,
                          noise=track.noise)
    for axis in ("surge", "sway"):
        assert not ident.axis_identified(axis)
        assert D.NOISE in ident.axis_causes(axis), (axis, [ident.why(j) for j in D.AXIS_COEFFICIENTS[axis]])
    x_uu = DRAG_NAMES.index("X_uu")
    assert ident.cause[x_uu] == D.NOISE and "noise" in ident.why(x_uu) and "N·s²/m²" in ident.why(x_uu)
    for j in np.flatnonzero(TRUTH):  # what the clean run identifies is put down to noise here, never excitation
        assert ident.status[j] == IDENTIFIED or ident.cause[j] == D.NOISE, (DRAG_NAMES[j], ident.why(j))
    assert np.all(ident.d[~np.isnan(ident.d)] >= 0.0)
    # the same run without the noise check cannot tell: nothing is put down to noise
    blind = identify_drag(t, tau_net, BODY, nu=track.nu, use=track.ok, lag_s=0.2, window_s=track.position_window_s,
                          noise=track.noise, noise_trials=0)
    assert np.all(np.isnan(blind.noise_sd))


def test_smooth_track_checks_its_arguments():
    t = np.arange(50) * 0.1
    with pytest.raises(InputError, match="at least 5"):
        D.smooth_track(t, t[:3], np.zeros((3, 2)), t, np.zeros(50))
    with pytest.raises(ShapeError, match="fix_ne"):
        D.smooth_track(t, t, np.zeros((50, 3)), t, np.zeros(50))
    with pytest.raises(InputError, match="position_window_s"):
        D.smooth_track(t, t, np.zeros((50, 2)), t, np.zeros(50), position_window_s=-1.0)
