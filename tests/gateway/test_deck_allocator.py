"""The loop's deck allocation is smooth in time when the deck drifts past the platform's reach.

The allocator recomputes the platform's largest offset every few cycles; used as it
is, that staircase stepped the head's target by 0.1–1 mm in single cycles (10 m/s²
at 250 Hz), which the robot's acceleration window then clamped until the IK fell
behind (``paper-moving`` flown on the cell's sensors aborted in SEARCH).
"""

from __future__ import annotations

import numpy as np

from controller.scenario_spec import flight_scenario, load_scenario
from controller.stewart_kinematics import check_pose
from gateway.cell import build_geometry
from gateway.config import load_cell
from gateway.loop import DeckAllocator, pose


def _run(seconds: float) -> tuple[float, np.ndarray, np.ndarray, list[np.ndarray]]:
    geom = build_geometry(load_cell())
    deck = flight_scenario(load_scenario("paper-moving")).deck  # 0.5 m/s drift, ±0.1 m heave
    alloc = DeckAllocator(geom)
    dt = geom.dt_s
    heads, desired, platform = [], [], []
    for k in range(round(seconds / dt)):
        s = deck.state(k * dt)
        X_PD = geom.mapping.deck_target(pose(s.p, s.rpy))
        X_plat, correction = alloc(X_PD)
        heads.append(correction[:3, 3].copy())  # what the allocation adds to the head's target
        desired.append(X_PD[:3, 3].copy())
        platform.append(X_plat)
    return dt, np.array(heads), np.array(desired), platform


def _peak_accel(x: np.ndarray, dt: float) -> float:
    return float(np.abs(np.diff(x, n=2, axis=0)).max() / (dt * dt))


def test_the_head_correction_has_no_step_while_the_deck_drifts_past_the_knee() -> None:
    dt, corr, desired, _platform = _run(30.0)
    offset = np.linalg.norm(desired - desired[0], axis=1)
    assert offset.max() > 1.0  # 15 m of world drift at 0.2 scale: far past the platform's reach
    assert np.linalg.norm(corr[-1]) > 0.5  # the robot takes most of it
    # The desired deck motion itself accelerates at ~0.02 m/s² (the heave); the staircase
    # gave steps of 10 m/s² and more.
    assert _peak_accel(corr, dt) < 0.5
    assert _peak_accel(desired + corr, dt) < 0.5  # the platform's own share too


def test_the_platform_share_stays_within_its_stroke() -> None:
    dt, _corr, _desired, platform = _run(30.0)
    geom = build_geometry(load_cell())
    for X in platform[:: round(0.1 / dt)]:
        assert check_pose(geom.platform, X[:3, 3], X[:3, :3]).ok
