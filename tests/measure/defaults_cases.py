"""Small deterministic cases whose outputs with the DEFAULT options are frozen in
``tests/data/defaults_0b0eea7.npz``, written by the code of commit 0b0eea7 (before
``refine_occluded(order_test=...)`` and the locator's ``detect_blur`` existed):
the options' defaults must leave those outputs as they were.

Regenerate (only when a change of the defaults' numbers is intended and documented)::

    git archive 0b0eea7 src | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old/src python tests/measure/defaults_cases.py tests/data/defaults_0b0eea7.npz

Only API that existed at 0b0eea7 is used here.
"""

import sys
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from disc_helpers import camera_template, packed_frame  # noqa: E402
from ring_helpers import bead_frames  # noqa: E402

D, R, SS, BLUR = 10.0, 5.0, 11, 1.3


def occlusion_case() -> dict:
    """``refine_occluded`` with its defaults on a blurred packed frame of 64 grains (a
    third pushed towards a neighbour, drawn in row order: disc_helpers.packed_frame),
    started where trackpy's centroids put them."""
    import trackpy

    from granshear.measure.occlusion import refine_occluded

    rng = np.random.default_rng(230001)
    img, _ = packed_frame(rng, R, D, BLUR, 0.02, shuffle=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tp = trackpy.locate(img, 7, separation=0.6 * D, noise_size=1.0, smoothing_size=SS,
                            minmass=0, engine="python")
    x, y, a, err, info = refine_occluded(
        img, tp.x.to_numpy(), tp.y.to_numpy(), camera_template(R, D, 0.5, BLUR),
        noise_size=0.0, smoothing_size=SS, fit_radius=3.5, occluder_radius=R,
        edge_width=float(np.sqrt(1 + 12 * BLUR ** 2)), full=True)
    return {"occ_x": x, "occ_y": y, "occ_a": a, "occ_err": err,
            "occ_pairs": np.asarray(info["pairs"]), "occ_order": np.asarray(info["order"])}


def locate_case() -> dict:
    """``default_locate_parameters`` and ``locate_frames`` with their defaults on three
    frames of bright-centred beads (ring_helpers, ``ring=0``)."""
    from granshear.measure.locate import default_locate_parameters, locate_frames

    frames, _ = bead_frames(np.random.default_rng(2), ring=0.0)
    p = default_locate_parameters(frames, 11.0)
    f = locate_frames(np.array(frames), p, progress=False)
    d = asdict(p)
    scalars = {k: d[k] for k in ("diameter", "separation", "minmass", "noise_size",
                                 "smoothing_size", "noise_sigma", "refine_fit_radius",
                                 "refine_step")}
    out = {f"loc_{k}": np.float64(v) for k, v in scalars.items()}
    out["loc_template"] = np.asarray(d["refine_template"], dtype=float)
    for c in ("frame", "x", "y", "mass"):
        out[f"loc_f_{c}"] = f[c].to_numpy()
    return out


if __name__ == "__main__":
    import granshear

    print("granshear from", granshear.__file__)
    np.savez_compressed(sys.argv[1], **occlusion_case(), **locate_case())
