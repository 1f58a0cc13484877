"""What estimate_occlusion_model chooses for (R, w) on a movie, on the grid extended to 0.5 D
(validation 10 (n), validation/camera_edge_w.csv).
python benchmarks/camera_edge_w.py LABEL MOVIE"""
import json
import sys

import numpy as np

import granshear.measure.occlusion as occ
from granshear.dem.camera import read_camera_geometry
from granshear.measure.locate import default_locate_parameters, sample_frames
from granshear.measure.reading import open_movie

occ.EDGE_GRID = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5)
orig = occ.estimate_occlusion_model
cap = {}
def wrap(*a, **k):
    r = orig(*a, **k); cap['info'] = r[3]; cap['R'] = r[1]; cap['w'] = r[2]; return r
occ.estimate_occlusion_model = wrap
label, movie = sys.argv[1], sys.argv[2]
g = read_camera_geometry(movie); D = float(g["px_per_d"])
with open(movie + ".meta.json") as fh:
    meta = json.load(fh)["parameters"]["camera"]
walls = {"center": tuple(float(c) for c in g["center_px"]),
         "inner_radius": float(g["inner_radius_px"]), "grain_diameter": D, "gap": None}
lp = default_locate_parameters(sample_frames(open_movie(movie)), D, refine="occlusion",
                               walls=walls)
gs = {tuple(map(float, k.split(','))): v for k, v in cap['info']['grid_ss'].items()}
old = min((k for k in gs if k[1] <= 0.3), key=gs.get); new = min(gs, key=gs.get)
res = {"movie": label, "px_per_d": D, "blur": meta["blur"], "old_R": old[0] * D / 2,
       "old_w": old[1] * D, "new_R": new[0] * D / 2, "new_w": new[1] * D,
       "w_psf": float(np.sqrt(1 + 12 * meta["blur"] ** 2)),
       "grid_ss": {f"{a:g},{b:g}": v for (a, b), v in gs.items()}}
print(json.dumps(res), flush=True)
