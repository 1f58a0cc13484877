"""Hidden grain's bias against the occluder's edge width w on blurred synthetic pairs
(noiseless; validation 10 (n), table validation/camera_edge_synth.csv).
python benchmarks/camera_edge_synth.py"""
import numpy as np
from scipy import ndimage

from granshear.measure.occlusion import refine_occluded
from granshear.measure.refine import SpotTemplate

STEP=0.5
def setup(D):
    R=D/2; tp=int(0.8*D); tp = tp if tp%2 else tp-1
    ss=int(D) if int(D)%2 else int(D)+1
    return R, 0.5*tp, ss
def raw_spot(r,R): return np.where(r<R,0.25+0.75*np.sqrt(np.clip(1-(r/R)**2,0,None)),0.0)
def draw(grains,blur,R,shape,sub=4):
    ny,nx=shape; g=(np.arange(sub)+0.5)/sub-0.5
    Y,X=np.meshgrid((np.arange(ny)[:,None]+g).ravel(),(np.arange(nx)[:,None]+g).ravel(),indexing="ij")
    img=np.full(Y.shape,0.05)
    for x,y,a in grains:
        r=np.hypot(X-x,Y-y); img=np.where(r<R,a*raw_spot(r,R),img)
    if blur: img=ndimage.gaussian_filter(img,blur*sub)
    return img.reshape(ny,sub,nx,sub).mean(axis=(1,3))
def template(blur,R,D,sub=8):
    g=(np.arange(64*sub)+0.5)/sub; Y,X=np.meshgrid(g,g,indexing="ij"); r=np.hypot(X-32.0,Y-32.0)
    im=np.where(r<R,raw_spot(r,R),0.0)
    if blur: im=ndimage.gaussian_filter(im,blur*sub)
    im=ndimage.uniform_filter(im,sub); k=STEP*np.arange(int(0.75*D/STEP)+1)
    v=ndimage.map_coordinates(im,[np.full(k.size,32.0*sub-0.5),32.0*sub-0.5+k*sub],order=1)
    return SpotTemplate(STEP,tuple(v/v[0]))
def bias(D,blur,sep,w,noise=0.0,n=1,rng=None,shape=(64,72)):
    R,fr,ss=setup(D)
    gr=[(24.3,31.6,1.0),(24.3+sep*D,31.6+0.6,1.0)]
    clean=draw(gr,blur,R,shape); tm=template(blur,R,D); truth=np.array([g[:2] for g in gr])
    xs=[]
    for _ in range(n):
        img=clean+(noise*rng.standard_normal(clean.shape) if noise else 0)
        x,y,_,_=refine_occluded(img,truth[:,0]+0.2,truth[:,1]-0.2,tm,noise_size=0.0,smoothing_size=ss,
                                fit_radius=fr,occluder_radius=R,edge_width=w)
        xs.append(np.c_[x,y])
    xs=np.array(xs); b=xs.mean(0)-truth
    sc=np.sqrt(0.5*(xs[:,:,0].var(0,ddof=1)+xs[:,:,1].var(0,ddof=1))) if n>1 else np.full(2,np.nan)
    return b, sc
if __name__=="__main__":
    print("D blur sep w  hidden_dx hidden_dy |b_hidden| |b_front|")
    for D in (10.,12.):
        for blur in (0.0,0.8,1.3,1.6):
            for sep in (0.6,0.7,0.8,0.9):
                row=[]
                for w in (0.5,1.0,2.0,3.0,4.0,5.0,6.0):
                    b,_=bias(D,blur,sep,w)
                    row.append(f"{w:g}:{np.hypot(*b[0]):.3f}/{np.hypot(*b[1]):.3f}")
                print(D,blur,sep," ".join(row),flush=True)
