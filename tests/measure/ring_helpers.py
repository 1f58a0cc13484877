"""Synthetic frames of touching white beads under a ring light, with known centres: a
diffuse dome and a thin bright ring highlight at half the radius, brighter on one side
(a different side per grain), drawn back to front on sub-pixels."""

import numpy as np


def ring_spot(r, phi, R, side, ring=1.0):
    """A white bead of radius ``R`` (px): a diffuse dome (0.1 + 0.9 cos of the normal) plus a ring of width
    0.06 R at 0.5 R whose brightness is 1 + 0.3 cos(phi - ``side``) (``ring`` scales it;
    0 gives a bright-centred blob)."""
    dome = np.where(r < R, 0.1 + 0.9 * np.sqrt(np.clip(1 - (r / R) ** 2, 0, None)), 0.0)
    hl = ring * (1 + 0.3 * np.cos(phi - side)) * np.exp(-0.5 * ((r - 0.5 * R) / (0.06 * R)) ** 2)
    return dome + np.where(r < R, hl, 0.0)


def bead_frames(rng, n_frames=3, D=11.0, shape=(110, 120), ring=1.0, sub=4, noise=0.01):
    """``n_frames`` frames of a jittered hexagonal packing of touching beads (spacing
    1.02 D, jitter 0.08 D) and their true centres ``(x, y)`` per frame (px)."""
    ny, nx = shape
    R = 0.5 * D
    g = (np.arange(sub) + 0.5) / sub - 0.5
    Y, X = np.meshgrid((np.arange(ny)[:, None] + g).ravel(), (np.arange(nx)[:, None] + g).ravel(),
                       indexing="ij")
    frames, truth = [], []
    a = 1.02 * D
    for _ in range(n_frames):
        pts = [(i * a + (j % 2) * a / 2 + 4, j * a * np.sqrt(3) / 2 + 4)
               for j in range(int(ny / (a * 0.87)) + 1) for i in range(int(nx / a) + 1)]
        pts = np.array(pts) + rng.uniform(-0.08 * D, 0.08 * D, (len(pts), 2))
        img = np.full(Y.shape, 0.02)
        for (x, y), side in zip(pts, rng.uniform(0, 2 * np.pi, len(pts))):
            r = np.hypot(X - x, Y - y)
            img = np.where(r < R, ring_spot(r, np.arctan2(Y - y, X - x), R, side, ring), img)
        img = img.reshape(ny, sub, nx, sub).mean(axis=(1, 3))
        img = img + rng.normal(0, noise, img.shape)
        frames.append(np.clip(np.rint(4000 * img), 0, 65535).astype(np.uint16))
        inside = (pts[:, 0] > R) & (pts[:, 0] < nx - 1 - R) & (pts[:, 1] > R) \
            & (pts[:, 1] < ny - 1 - R)
        truth.append(pts[inside])
    return frames, truth
