"""Diagnosis of the DEM fluctuation excess: split the camera's tracks wherever the true
grain under a feature changes (a hop across an occlusion), then compare again.

    python benchmarks/camera_hops.py   (movie and tracks as in camera_validation.py)

Writes docs/validation/camera_dem_hops_split.csv.
"""
import numpy as np, pandas as pd
from scipy.spatial import cKDTree
from granshear.dem.camera import compare_camera
tr=pd.read_parquet('/tmp/camera10/dem/cmp_fit2/tracks.parquet')
tt=pd.read_csv('/tmp/camera10/dem/movie.truth.csv')
off = np.array([-0.84, -0.61])  # the highlight's offset (px): mean of camera - truth
tp=np.full(len(tr),-1); tr=tr.sort_values(['frame','particle']).reset_index(drop=True)
for f,idx in tr.groupby('frame').indices.items():
    q=tr.iloc[idx]; g=tt[tt.frame==f]
    d,i=cKDTree(np.c_[g.x,g.y]).query(np.c_[q.x,q.y]-off)
    tp[idx]=np.where(d<3,g.particle.values[i],-1)
tr['tp']=tp
tr=tr.sort_values(['particle','frame']).reset_index(drop=True)
prev=tr.groupby('particle').tp.shift(1)
brk=(prev!=tr.tp)|(tr.tp<0)
seg=brk.groupby(tr.particle).cumsum()
clean=tr.copy(); clean['particle']=tr.particle.astype(np.int64)*1000+seg
clean=clean[clean.tp>=0]
print("kept rows", len(clean)/len(tr))
r=compare_camera('/tmp/camera10/dem/movie.tif', tracks=clean.drop(columns=['tp']),
                 strides=(1,5,10), min_steps=2000)
t=r['table']
print(t.pivot_table(index='y',columns='stride',values=['v_rel','dv_perp_rel','dv_par_rel']).round(3).to_string())
t.to_csv('docs/validation/camera_dem_hops_split.csv', index=False, float_format='%.5g')
