"""Synthetic movie -> track -> profiles recovers the ground truth.

Pipeline without any user geometry: :func:`track_movie` estimates the cell
centre and inner radius from the flow, and those estimates are handed to
:func:`compute_profiles` (bins of 1 d starting at the inner wall, so bin
centres sit on the synthetic rows at y = 0.5, 1.5, ...).

Truth: the realized per-row mean and RMS of the exact steps of the same
synthetic grains over the same frames (``truth_steps``), which removes the
sampling noise of the prescribed random process; the prescribed profile is
checked too, with the bootstrap error of the profile added to the tolerance.

"Resolved" bins:
* mean velocity: relative bootstrap error ``v_err / v <= 0.1``;
* fluctuations: true RMS >= 0.15 px/frame, i.e. above the step noise
  ``sqrt(2) * 0.1 px`` of the measured locating error (0.10-0.14 px RMS per
  coordinate, see test_tracking); the paper quotes the same 0.1 px/frame
  resolution.  Below it the noise correction decides the result: trackpy's
  ``ep`` (~0.014 px here) is below the step noise seen on the slowest rows
  (~0.025 px per coordinate), so the fluctuations come out too large there
  (up to 2x at y = 15.5 d).
"""

import numpy as np
import pytest

from granshear.measure.profiles import compute_profiles
from granshear.measure.synthetic import make_movie, truth_steps
from granshear.measure.tracking import track_movie

D = 12.0


@pytest.mark.parametrize("v_wall", [0.3, 0.7])
def test_movie_to_profiles(v_wall):
    m = make_movie(n_frames=40, v_wall=v_wall, rng=np.random.default_rng(20011307))
    res = track_movie(m.frames, D, refine="fit", progress=False)
    g = res.link.geometry
    assert g.kind == "circular"
    prof = compute_profiles(res.tracks, center=g.center, inner_radius=g.inner_radius,
                            grain_diameter=D, rng=np.random.default_rng(1))
    tb = prof.table.set_index(prof.table["y"].round(3))
    st = truth_steps(m.truth, m.cell).groupby("y_d").agg(
        v=("dpar", "mean"), dv_par=("dpar", "std"), dv_perp=("dperp", "std"))
    st.index = st.index.round(3)
    rows = st.index.intersection(tb.index)
    assert len(rows) >= 12
    checked_v, checked_dv = 0, 0
    for y in rows:
        t, b = st.loc[y], tb.loc[y]
        if b["v_err"] <= 0.1 * abs(b["v"]):
            assert b["v"] == pytest.approx(t["v"], rel=0.03), f"V at y={y}"
            checked_v += 1
        pres = m.profiles.set_index(m.profiles["y"].round(3)).loc[y]
        assert abs(b["v"] - pres["v"]) <= 0.03 * pres["v"] + 3 * b["v_err"], f"V(y={y})"
        for comp in ("dv_par", "dv_perp"):
            if t[comp] * D >= 0.15:
                assert b[comp] == pytest.approx(t[comp], rel=0.10), f"{comp} at y={y}"
                checked_dv += 1
    # measured: V checked in bins y <= 10.5 (0.3) / 11.5 (0.7), fluctuations y <= 7.5
    assert checked_v >= 9 and checked_dv >= 12
