"""The occlusion model's order decision on blurred synthetic pairs of known truth
(docs/validation.md Sec. 10 (q); table validation/camera_order_synth.csv).

Two hard-edged lit discs (tests/measure/disc_helpers.py), the back one drawn first, their
centre distance ``sep`` D in a random direction, random sub-pixel positions and
amplitudes 0.8-1, Gaussian PSF ``blur`` px, pixel noise 0.02 of the peak; the true raw
template, the true occluder radius and the PSF-matched edge w = (1 + 12 blur^2)^1/2 px
(what the movies' self-measurement chooses to within 0.8-1.0, Sec. 10 (n)); starting
positions trackpy's (``trackpy.locate``, the pipeline's diameter).  For each draw: the
order found (right / wrong / none) and both centres' errors.

    python benchmarks/camera_order_synth.py OUT.csv [fixed] [refit] [--draws N]
    python benchmarks/camera_order_synth.py --summary OUT.csv
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pandas as pd
import trackpy

sys.path.insert(0, "tests/measure")
from disc_helpers import camera_template, draw_discs

from granshear.measure import occlusion as occ

STEP = 0.5
SHAPE = (64, 72)


def _odd(v):
    v = round(v)
    return v if v % 2 else v + 1


def one(D, blur, sep, rng, order_test, noise=0.02):
    R = D / 2
    fr = 0.5 * _odd(0.8 * D)
    ss = _odd(D)
    w = float(np.sqrt(1 + 12 * blur ** 2))
    th = rng.uniform(0, 2 * np.pi)
    c = np.array([SHAPE[1] / 2, SHAPE[0] / 2]) + rng.uniform(-0.5, 0.5, 2)
    back = c - 0.5 * sep * D * np.array([np.cos(th), np.sin(th)])
    front = c + 0.5 * sep * D * np.array([np.cos(th), np.sin(th)])
    amp = rng.uniform(0.8, 1.0, 2)
    img = draw_discs([(*back, amp[0]), (*front, amp[1])], R, SHAPE, blur)
    img = img + noise * rng.standard_normal(img.shape)
    f = trackpy.locate(img, _odd(0.8 * D), separation=0.6 * D, noise_size=1.0,
                       smoothing_size=ss, minmass=0, topn=2, engine="python")
    truth = np.array([back, front])
    if len(f) < 2:
        return None
    P = f[["x", "y"]].to_numpy()
    d = np.hypot(*(P[:, None, :] - truth[None, :, :]).transpose(2, 0, 1))
    k = np.argmin(d, axis=0)
    if k[0] == k[1] or d[k, [0, 1]].max() > 0.35 * D:
        return None
    x0, y0 = P[k, 0], P[k, 1]
    kw = {"order_test": order_test}
    x, y, _, _, info = occ.refine_occluded(
        img, x0, y0, camera_template(R, D, STEP, blur), noise_size=0.0, smoothing_size=ss,
        fit_radius=fr, occluder_radius=R, edge_width=w, full=True, **kw)
    o = int(info["order"][0]) if len(info["order"]) else 0
    pr = info["pairs"][0] if len(info["pairs"]) else (0, 1)
    chosen = -1 if o == 0 else int(pr[0] if o == 1 else pr[1])
    dec = "none" if chosen < 0 else ("right" if chosen == 1 else "wrong")
    u = np.array([np.cos(th), np.sin(th)])  # pair axis, back -> front
    eb = np.array([x[0], y[0]]) - back
    ef = np.array([x[1], y[1]]) - front
    e0 = np.array([x0[0], y0[0]]) - back
    return {"D": D, "blur": blur, "sep": sep, "decision": dec,
            "back_err": float(np.hypot(*eb)), "back_axial": float(eb @ u),
            "front_err": float(np.hypot(*ef)), "front_axial": float(ef @ u),
            "start_back_axial": float(e0 @ u)}


def main(out, *args):
    draws = 24
    tests = []
    a = list(args)
    while a:
        v = a.pop(0)
        if v == "--draws":
            draws = int(a.pop(0))
        else:
            tests.append(v)
    tests = tests or ["refit"]
    rows = []
    c0 = time.process_time()
    for t in tests:
        rng = np.random.default_rng(7)  # the same draws for every order test
        for D in (10.0, 12.0):
            for blur in (0.0, 0.8, 1.3, 1.6):
                for sep in (0.5, 0.6, 0.7, 0.8, 0.9):
                    for _ in range(draws):
                        r = one(D, blur, sep, rng, t)
                        if r is not None:
                            rows.append({"order_test": t, **r})
    tab = pd.DataFrame(rows)
    tab.to_csv(out, index=False, float_format="%.4g")
    summarize(tab, out)
    print(f"CPU {time.process_time() - c0:.1f} s")


def summarize(tab, out):
    """Per (order test, D, blur, sep): the decisions' shares and both centres' bias along
    the pair's axis ``u``, back to front (px), and RMS error (px); and per
    decision over D and sep.  Written beside ``out`` (``.summary.csv``)."""
    g = tab.groupby(["order_test", "D", "blur", "sep"])
    s = g.decision.value_counts(normalize=True).unstack(fill_value=0.0)
    s["back_bias_axial"] = g.back_axial.mean()
    s["back_rms"] = np.sqrt(g.back_err.apply(lambda v: np.mean(v ** 2)))
    s["front_bias_axial"] = g.front_axial.mean()
    s["front_rms"] = np.sqrt(g.front_err.apply(lambda v: np.mean(v ** 2)))
    s["n"] = g.size()
    pd.set_option("display.width", 200)
    print(s.round(3).to_string())
    by = tab.groupby(["order_test", "blur", "decision"])
    print(pd.DataFrame({"n": by.size(), "back_axial": by.back_axial.mean(),
                        "back_rms": np.sqrt(by.back_err.apply(lambda v: np.mean(v ** 2))),
                        "front_axial": by.front_axial.mean(),
                        "front_rms": np.sqrt(by.front_err.apply(lambda v: np.mean(v ** 2)))})
          .round(3).to_string())
    s.reset_index().to_csv(str(out).replace(".csv", ".summary.csv"), index=False,
                           float_format="%.4g")


if __name__ == "__main__":
    if sys.argv[1] == "--summary":  # the summary of a table already made
        summarize(pd.read_csv(sys.argv[2]), sys.argv[2])
    else:
        main(*sys.argv[1:])
