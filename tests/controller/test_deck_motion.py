"""Deck motion: JONSWAP per DNV, sea-state amplitudes, Froude scaling, seeding, vectorised track."""

import math

import numpy as np
import pytest

from controller.deck import Harmonic, MovingDeck
from controller.deck_motion import (
    SEA_STATES,
    SeaDeckParams,
    deck_track,
    encounter_frequency,
    heave_band_rad_s,
    jonswap,
    jonswap_gamma,
    sea_deck,
    sea_harmonics,
)


def test_jonswap_gamma_follows_the_dnv_rule():
    assert jonswap_gamma(4.0, 7.0) == 5.0  # Tp/√Hs = 3.5
    assert jonswap_gamma(1.0, 6.0) == 1.0  # 6.0
    assert jonswap_gamma(4.0, 8.6) == pytest.approx(math.exp(5.75 - 1.15 * 4.3))


@pytest.mark.parametrize("gamma", [1.0, 3.3, 5.0])
def test_jonswap_holds_the_energy_of_its_significant_wave_height(gamma):
    w = np.linspace(0.05, 6.0, 20000)
    m0 = np.trapezoid(jonswap(w, 2.0, 8.0, gamma), w)
    assert 4.0 * math.sqrt(m0) == pytest.approx(2.0, rel=0.03)  # Hs = 4·√m0


def test_sea_state_heave_has_the_tabulated_significant_amplitude_at_model_scale():
    for code, sig_amp in ((3, 0.44), (4, 0.94), (5, 1.62)):
        ss = SEA_STATES[code]
        heave, _, _ = sea_harmonics(SeaDeckParams(ss, froude_scale=10.0), np.random.default_rng(1))
        sigma = math.sqrt(sum(h.amplitude**2 for h in heave) / 2.0)
        assert 2.0 * sigma == pytest.approx(sig_amp / 10.0, rel=0.02)


def test_froude_scaling_makes_times_faster_by_sqrt_lambda():
    ss = SEA_STATES[4]
    one, _, _ = sea_harmonics(SeaDeckParams(ss, froude_scale=1.0), np.random.default_rng(3))
    ten, _, _ = sea_harmonics(SeaDeckParams(ss, froude_scale=10.0), np.random.default_rng(3))
    for a, b in zip(one, ten, strict=True):
        assert b.omega_rad_s == pytest.approx(a.omega_rad_s * math.sqrt(10.0))
        assert b.amplitude == pytest.approx(a.amplitude / 10.0)


def test_encounter_frequency_head_seas_raise_it():
    w = np.array([0.5, 1.0])
    we = encounter_frequency(w, 5.0, math.pi)
    assert np.allclose(we, w + w**2 * 5.0 / 9.80665)


def test_same_seed_same_sea_other_seed_other_sea():
    p = SeaDeckParams(SEA_STATES[4])
    a = sea_deck((0, 0, 1), (0.5, 0, 0), p, np.random.default_rng(5))
    b = sea_deck((0, 0, 1), (0.5, 0, 0), p, np.random.default_rng(5))
    c = sea_deck((0, 0, 1), (0.5, 0, 0), p, np.random.default_rng(6))
    assert a == b and a != c


def test_vectorised_track_equals_the_deck_state():
    deck = MovingDeck(
        (1.0, 2.0, 1.5),
        (0.3, -0.2, 0.0),
        heave=(Harmonic(0.1, 1.3, 0.2), Harmonic(0.05, 2.1)),
        roll=(Harmonic(0.02, 0.9),),
        pitch=(Harmonic(0.01, 1.7, 1.0),),
    )
    t = np.linspace(0.0, 20.0, 37)
    tr = deck_track(deck, t)
    for i, ti in enumerate(t):
        s = deck.state(float(ti))
        assert np.allclose(tr.p[i], s.p) and np.allclose(tr.v[i], s.v)
        assert np.allclose(tr.rpy[i], s.rpy) and np.allclose(tr.rpy_rate[i], s.rpy_rate)


def test_heave_band_holds_the_variance():
    deck = MovingDeck(
        (0, 0, 0), heave=(Harmonic(0.1, 1.0), Harmonic(0.1, 2.0), Harmonic(0.001, 9.0))
    )
    lo, hi = heave_band_rad_s(deck)
    assert lo == 1.0 and hi == 2.0
    assert heave_band_rad_s(MovingDeck((0, 0, 0))) == (0.0, 0.0)


def test_lever_arm_adds_pitch_to_the_spot_heave():
    p0 = SeaDeckParams(SEA_STATES[4])
    p1 = SeaDeckParams(SEA_STATES[4], lever_arm_m=(20.0, 0.0))
    h0, _, pitch = sea_harmonics(p0, np.random.default_rng(2))
    h1, _, _ = sea_harmonics(p1, np.random.default_rng(2))
    assert len(h1) == len(h0) + len(pitch)
