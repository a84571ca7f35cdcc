"""Deck estimator: harmonic banks through marker dropouts, latency, relative motion, gating.

GIVEN/WHEN/THEN scenarios on simulated time: the camera's relative fixes at
30 Hz (σ 5 mm), 60 ms late, the vehicle hovering or accelerating.
"""

import math

import numpy as np
import pytest

from controller.deck import Harmonic, MovingDeck
from controller.deck_estimator import DeckEstimator, DeckEstimatorParams
from controller.deck_motion import SEA_STATES, SeaDeckParams, deck_track, heave_band_rad_s, sea_deck

DT = 0.004
Z_B = 1.5  # vehicle height above the deck's mean


def _params(deck, bank=True):
    band = heave_band_rad_s(deck)
    sig = float(np.sqrt(sum(h.amplitude**2 for h in deck.heave) / 2.0))
    if not bank:  # a constant-velocity model only, as PX4's landing-target estimator
        return DeckEstimatorParams(heave_band_rad_s=(0.0, 0.0), vertical_accel_psd=0.05)
    return DeckEstimatorParams(heave_band_rad_s=(0.85 * band[0], 1.15 * band[1]), heave_sigma_m=sig)


def fly(
    deck, params, duration_s=40.0, dropout=(30.0, 2.0), latency_s=0.06, compensate=True, seed=0
):
    """Hover above the deck; returns (t, error of the relative z, its σ) after 10 s, and the
    error at the end of the dropout."""
    d = DeckEstimator(params)
    n = round(duration_s / DT)
    t = np.arange(n + 1) * DT
    tr = deck_track(deck, t)
    rng = np.random.default_rng(seed)
    lag = round(latency_s / DT)
    d.initialize(0.0, (0.0, 0.0, tr.p[0, 2] - Z_B), (0.0, 0.0, 0.0), (1e-4, 1e-4, 1e-4), 0.01)
    out, end_err = [], None
    for k in range(1, n):
        d.predict(t[k], (0.0, 0.0, 0.0))
        if k % 8 == 0 and k > lag:
            km = k - lag
            if not dropout[0] <= t[km] < dropout[0] + dropout[1]:
                z = tr.p[km, 2] - Z_B + 0.005 * rng.standard_normal()
                d.update_relative(t[k], t[km] if compensate else t[k], (0.0, 0.0, z), (0.005,) * 3)
        e = d.estimate((0.0, 0.0, Z_B), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        err = e.relative[2] - (tr.p[k, 2] - Z_B)
        if t[k] > 10.0:
            out.append((t[k], err, e.sigma_relative[2]))
        if abs(t[k] - sum(dropout)) < DT / 2:
            end_err = err
    return np.array(out), end_err


def test_given_a_ship_heave_when_the_marker_drops_for_2_s_then_the_bank_holds_where_cv_drifts():
    # Two swell components (periods 6 s and 9 s, 0.25 m and 0.15 m): a narrow-band ship heave.
    deck = MovingDeck(
        (0.0, 0.0, 0.0),
        heave=(Harmonic(0.25, 2 * math.pi / 6.0), Harmonic(0.15, 2 * math.pi / 9.0, 1.0)),
    )
    p = DeckEstimatorParams(heave_band_rad_s=(0.6, 1.2), heave_sigma_m=0.2)
    bank = [abs(fly(deck, p, seed=s)[1]) for s in range(3)]
    cv = [abs(fly(deck, _params(deck, bank=False), seed=s)[1]) for s in range(3)]
    assert max(bank) < 0.03
    assert min(cv) > 5.0 * max(bank)


def test_given_a_froude_scaled_ss4_sea_when_the_marker_drops_for_2_s_then_the_bank_halves_cv():
    bank, cv = [], []
    for s in range(5):
        deck = sea_deck(
            (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), SeaDeckParams(SEA_STATES[4]), np.random.default_rng(s)
        )
        bank.append(abs(fly(deck, _params(deck), seed=s)[1]))
        cv.append(abs(fly(deck, _params(deck, bank=False), seed=s)[1]))
    assert np.mean(bank) < 0.5 * np.mean(cv)
    assert np.mean(bank) < 0.08  # heave σ 4.7 cm


def test_given_camera_fixes_when_tracking_then_the_estimate_is_consistent_or_conservative():
    deck = sea_deck(
        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), SeaDeckParams(SEA_STATES[4]), np.random.default_rng(7)
    )
    out, _ = fly(deck, _params(deck), dropout=(1e9, 1.0))
    nees = np.mean((out[:, 1] / out[:, 2]) ** 2)
    assert 0.25 <= nees <= 1.5
    assert np.sqrt(np.mean(out[:, 1] ** 2)) < 0.01


def test_given_60_ms_camera_latency_when_compensated_then_the_heave_has_no_phase_lag():
    deck = MovingDeck((0.0, 0.0, 0.0), heave=(Harmonic(0.2, 2 * math.pi / 4.0),))
    p = DeckEstimatorParams(heave_band_rad_s=(1.4, 1.7), heave_sigma_m=0.15)
    good, _ = fly(deck, p, latency_s=0.1, dropout=(1e9, 1.0))
    late, _ = fly(deck, p, latency_s=0.1, dropout=(1e9, 1.0), compensate=False)
    rms_good = np.sqrt(np.mean(good[:, 1] ** 2))
    rms_late = np.sqrt(np.mean(late[:, 1] ** 2))
    assert rms_good < 0.005
    assert rms_late > 3.0 * rms_good  # 0.1 s at 0.3 m/s of heave rate ≈ 2 cm


def test_given_an_accelerating_vehicle_when_fed_its_acceleration_then_relative_stays_accurate():
    # Deck fixed at the origin; the vehicle swings ±2 m in x at 1 rad/s. Relative = −p_B.
    d = DeckEstimator(DeckEstimatorParams())
    rng = np.random.default_rng(3)
    d.initialize(0.0, (0.0, 0.0, -2.0), (-2.0, 0.0, 0.0), (1e-4,) * 3, 1e-4)
    errs = []
    for k in range(1, 5000):
        t = k * DT
        a = (-2.0 * math.sin(t), 0.0, 0.0)
        d.predict(t, a)
        if k % 8 == 0:
            tm = t - 0.06
            r = (-2.0 * math.sin(tm) + 0.005 * rng.standard_normal(), 0.0, -2.0)
            d.update_relative(t, tm, r, (0.005,) * 3)
        errs.append(d.estimate((0, 0, 0), (0, 0, 0), (0, 0, 0)).relative[0] + 2.0 * math.sin(t))
    assert np.sqrt(np.mean(np.square(errs[500:]))) < 0.008  # fixes: σ 5 mm


def test_given_a_long_dropout_and_a_moved_deck_when_fixes_return_then_it_reinitialises():
    d = DeckEstimator(DeckEstimatorParams())
    d.initialize(0.0, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), (1e-4,) * 3, 1e-4)
    for k in range(1, 250):
        d.predict(k * DT, (0.0, 0.0, 0.0))
        if k % 8 == 0:
            d.update_relative(k * DT, k * DT, (0.0, 0.0, -2.0), (0.005,) * 3)
    gen = d.generation
    t = 250 * DT
    refused = 0
    for _ in range(40):
        t += 8 * DT
        d.predict(t, (0.0, 0.0, 0.0))
        if not d.update_relative(t, t, (1.5, 0.0, -2.0), (0.005,) * 3):
            refused += 1
    assert refused >= d.params.reinit_after_refusals - 1
    assert d.generation == gen + 1
    assert d.estimate((0, 0, 0), (0, 0, 0), (0, 0, 0)).relative[0] == pytest.approx(1.5, abs=0.05)


def test_the_quiet_window_prediction_sees_a_rising_heave():
    deck = MovingDeck((0.0, 0.0, 0.0), heave=(Harmonic(0.2, 2 * math.pi / 4.0),))
    p = DeckEstimatorParams(heave_band_rad_s=(1.4, 1.7), heave_sigma_m=0.15)
    d = DeckEstimator(p)
    tr = deck_track(deck, np.arange(3000) * DT)
    d.initialize(0.0, (0.0, 0.0, tr.p[0, 2] - Z_B), (0.0, 0.0, 0.0), (1e-4,) * 3, 0.01)
    s0 = d.prediction_sigma(2.0)
    for k in range(1, 3000):
        d.predict(k * DT, (0.0, 0.0, 0.0))
        if k % 8 == 0:
            d.update_relative(k * DT, k * DT, (0.0, 0.0, tr.p[k, 2] - Z_B), (0.005,) * 3)
    rate, _tilt = d.predict_quiet(np.linspace(0.0, 4.0, 41))
    assert rate == pytest.approx(0.2 * 2 * math.pi / 4.0, rel=0.15)  # the heave's peak rate
    sx, _sy, sz = d.prediction_sigma(2.0)
    # Observing shrinks what a 2 s dropout would cost, below the heave's own σ (0.14 m).
    assert sz < 0.5 * s0[2] and sz < 0.1 and sx < 0.1
