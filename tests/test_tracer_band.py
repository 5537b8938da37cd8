"""The tracer band's descent (Fig. 1) on synthetic bands whose answer is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hopperflow import analysis as an

R, R_F, Z_F = 10.0, 3.0, 50.0


def _band(rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """Grains uniform over the cylinder's disc, 120 d < z < 130 d."""
    r = R * np.sqrt(rng.uniform(0, 1, n)) * (R - 0.5) / R
    a = rng.uniform(0, 2 * np.pi, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(120, 130, n)])


def _moved(x0: np.ndarray, down: np.ndarray) -> np.ndarray:
    x = x0.copy()
    x[:, 2] -= down
    return x


def test_a_plug_with_a_slow_wall_layer_is_a_plug() -> None:
    rng = np.random.default_rng(1)
    x0 = _band(rng)
    r = np.hypot(x0[:, 0], x0[:, 1])
    speed = np.where(R - r < 1.0, 0.7, 1.0)  # the wall layer at 0.7 of the plug
    frames = [(0.0, x0), (60.0, _moved(x0, 60 * speed + rng.normal(0, 0.2, r.size)))]
    b = an.band_descent(frames, radius=R, r_f=R_F, z_f=Z_F)
    assert b.plug is True and b.drawn_out is None
    f = b.frames[1]
    assert f.n_through == 0 and f.n_funnel == 0
    assert f.descent == pytest.approx(60.0, abs=0.1)
    assert f.wall_ratio == pytest.approx(0.7, abs=0.02)
    assert b.thickness == pytest.approx(8.0, abs=0.3)


def test_a_band_whose_axis_runs_ahead_in_the_cylinder_is_no_plug() -> None:
    rng = np.random.default_rng(2)
    x0 = _band(rng)
    r = np.hypot(x0[:, 0], x0[:, 1])
    frames = [(0.0, x0), (50.0, _moved(x0, 50 * (1.2 - 0.4 * r / R)))]  # a parabola-like profile
    b = an.band_descent(frames, radius=R, r_f=R_F, z_f=Z_F)
    assert b.plug is False


def test_no_verdict_before_the_band_has_moved_by_its_thickness() -> None:
    rng = np.random.default_rng(3)
    x0 = _band(rng)
    b = an.band_descent([(0.0, x0), (1.0, _moved(x0, np.full(x0.shape[0], 2.0)))], radius=R, r_f=R_F, z_f=Z_F)
    assert b.plug is None and b.drawn_out is None


def _in_funnel(rng: np.random.Generator, n: int, rise: float, noise: float = 1.0) -> np.ndarray:
    """Grains in the funnel at z = 20 d + rise * r / R(z) (+ noise)."""
    rho = np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    z = 20.0 + rise * rho + rng.normal(0, noise, n)
    r = rho * (R_F + (R - R_F) * z / Z_F)
    return np.column_stack([r * np.cos(a), r * np.sin(a), z])


@pytest.mark.parametrize(("rise", "drawn"), [(25.0, True), (0.0, False)])
def test_the_band_is_drawn_out_when_it_rises_from_the_axis_to_the_cone(rise: float, drawn: bool) -> None:
    rng = np.random.default_rng(4)
    x0 = _band(rng, 2000)
    x1 = _in_funnel(rng, 2000, rise)
    b = an.band_descent([(0.0, x0), (500.0, x1)], radius=R, r_f=R_F, z_f=Z_F)
    assert b.drawn_out is drawn
    # the fit sees the cone's interior only: the rise over it is close to the one made
    assert b.frames[1].funnel_rise == pytest.approx(rise, abs=3.0)
    assert b.plug is None  # the band never was in the cylinder after tagging


def test_a_rise_within_its_error_of_the_thickness_tells_nothing() -> None:
    rng = np.random.default_rng(7)
    n = 40
    x0 = _band(rng, n)
    b = an.band_descent([(0.0, x0), (500.0, _in_funnel(rng, n, 8.0, noise=4.0))], radius=R, r_f=R_F, z_f=Z_F)
    f = b.frames[1]
    assert abs(f.funnel_rise - b.thickness) < 2 * f.funnel_rise_err
    assert b.drawn_out is None


def test_grains_back_on_top_are_through_and_left_out() -> None:
    rng = np.random.default_rng(5)
    x0 = _band(rng)
    x1 = _moved(x0, np.full(x0.shape[0], 20.0))
    x2 = _moved(x0, np.full(x0.shape[0], 40.0))
    gone = np.arange(x0.shape[0]) < 300
    x2[gone, 2] = 145.0  # through the aperture and landed on top of the pile
    x3 = _moved(x0, np.full(x0.shape[0], 45.0))
    x3[gone, 2] = 110.0  # still lower than tagged, but risen since the frame at t = 2: through
    b = an.band_descent([(0.0, x0), (1.0, x1), (2.0, x2), (3.0, x3)], radius=R, r_f=R_F, z_f=Z_F)
    assert [f.n_through for f in b.frames] == [0, 0, 300, 300]
    assert b.frames[3].descent == pytest.approx(45.0) and b.frames[3].median_z == pytest.approx(125.0 - 45.0, abs=0.5)
    assert b.plug is True


def test_frames_must_hold_the_same_grains() -> None:
    rng = np.random.default_rng(6)
    x0 = _band(rng, 100)
    with pytest.raises(ValueError, match="shape"):
        an.band_descent([(0.0, x0), (1.0, x0[:50])], radius=R, r_f=R_F, z_f=Z_F)
    with pytest.raises(ValueError, match="empty"):
        an.band_descent([], radius=R, r_f=R_F, z_f=Z_F)
    assert math.isnan(an.band_descent([(0.0, x0[:5])], radius=R, r_f=R_F, z_f=Z_F).frames[0].descent)
