"""Shared helpers of the tracking tests: ground-truth matching of located features."""

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree


def match_truth(features: pd.DataFrame, truth: pd.DataFrame, max_dist: float) -> pd.DataFrame:
    """Per feature: the truth particle within ``max_dist`` px (-1 if none) and the error."""
    f = features.reset_index(drop=True)
    tid = np.full(len(f), -1)
    ex = np.full(len(f), np.nan)
    ey = np.full(len(f), np.nan)
    for t, g in f.groupby("frame"):
        tr = truth[truth["frame"] == t]
        if not len(tr):
            continue
        d, i = cKDTree(tr[["x", "y"]].to_numpy()).query(g[["x", "y"]].to_numpy())
        ok = d < max_dist
        idx = g.index.to_numpy()[ok]
        tid[idx] = tr["particle"].to_numpy()[i[ok]]
        ex[idx] = g["x"].to_numpy()[ok] - tr["x"].to_numpy()[i[ok]]
        ey[idx] = g["y"].to_numpy()[ok] - tr["y"].to_numpy()[i[ok]]
    return f.assign(tid=tid, ex=ex, ey=ey)


def link_scores(tracks: pd.DataFrame, truth: pd.DataFrame, grain_diameter: float) -> dict:
    """Fraction of correct links and the linked steps of features matched to the truth."""
    m = match_truth(tracks, truth, 0.3 * grain_diameter).sort_values(["particle", "frame"])
    nxt = m.groupby("particle")[["frame", "tid", "x", "y"]].shift(-1)
    ok = ((nxt["frame"] == m["frame"] + 1) & (m["tid"] >= 0) & (nxt["tid"] >= 0)).to_numpy()
    correct = (m["tid"].to_numpy()[ok] == nxt["tid"].to_numpy()[ok])
    return {"fraction_correct": float(correct.mean()), "n_links": int(ok.sum()),
            "x0": m["x"].to_numpy()[ok], "y0": m["y"].to_numpy()[ok],
            "x1": nxt["x"].to_numpy()[ok], "y1": nxt["y"].to_numpy()[ok]}


def row_speed(scores: dict, cell, row_y: float) -> tuple[float, int]:
    """Mean arc-length step (d/frame) of linked steps starting in the row at ``row_y`` d."""
    cx, cy = cell.center
    D = cell.grain_diameter
    z0 = (scores["x0"] - cx) + 1j * (scores["y0"] - cy)
    z1 = (scores["x1"] - cx) + 1j * (scores["y1"] - cy)
    y = (np.abs(z0) - cell.inner_radius) / D
    sel = np.abs(y - row_y) < 0.5
    v = np.abs(z0[sel]) * np.angle(z1[sel] / z0[sel]) / D
    return float(v.mean()), int(sel.sum())
