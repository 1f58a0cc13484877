"""Shared helpers of the refinement tests: hard-edged lit discs of known truth, drawn
back to front on sub-pixels, and the raw spot an isolated one makes on that camera."""

import numpy as np
from scipy import ndimage

from granshear.measure.refine import SpotTemplate


def raw_spot(r, R):
    """A lit sphere of radius ``R`` (px) seen from above: bright centre, dark limb, zero
    beyond the edge."""
    return np.where(r < R, 0.25 + 0.75 * np.sqrt(np.clip(1 - (r / R) ** 2, 0, None)), 0.0)


def draw_discs(grains, R, shape=(64, 72), blur=0.0, sub=4):
    """Grains ``(x, y, amplitude)`` drawn back to front on ``sub`` x ``sub`` sub-pixels (a
    hard-edged disc of radius ``R``; each later grain hides the earlier ones), blurred by a
    Gaussian of ``blur`` px if given, averaged to pixels."""
    ny, nx = shape
    g = (np.arange(sub) + 0.5) / sub - 0.5
    Y, X = np.meshgrid((np.arange(ny)[:, None] + g).ravel(), (np.arange(nx)[:, None] + g).ravel(),
                       indexing="ij")
    img = np.full(Y.shape, 0.05)
    for x, y, a in grains:
        r = np.hypot(X - x, Y - y)
        img = np.where(r < R, a * raw_spot(r, R), img)
    if blur:
        img = ndimage.gaussian_filter(img, blur * sub)
    return img.reshape(ny, sub, nx, sub).mean(axis=(1, 3))


def camera_template(R, D, step, blur=0.0, sub=8):
    """The raw spot of an isolated grain as the camera of :func:`draw_discs` sees it (its
    blur and the pixel box), on knots ``k * step`` up to 0.75 ``D``."""
    g = (np.arange(64 * sub) + 0.5) / sub
    Y, X = np.meshgrid(g, g, indexing="ij")
    r = np.hypot(X - 32.0, Y - 32.0)
    im = np.where(r < R, raw_spot(r, R), 0.0)
    if blur:
        im = ndimage.gaussian_filter(im, blur * sub)
    im = ndimage.uniform_filter(im, sub)
    k = step * np.arange(int(0.75 * D / step) + 1)
    v = ndimage.map_coordinates(im, [np.full(k.size, 32.0 * sub - 0.5), 32.0 * sub - 0.5
                                     + k * sub], order=1)
    return SpotTemplate(step, tuple(v / v[0]))


def packed_frame(rng, R, D, blur, noise, shape=(110, 110), shuffle=True):
    """Rows of 64 grains 0.95 ``D`` apart, a third of them pushed 0.15-0.35 ``D`` towards a
    neighbour, amplitudes 0.8-1.0, drawn by :func:`draw_discs` (radius ``R``, ``blur`` px)
    plus white noise of ``noise``; ``shuffle``: at random depths (drawn back to front in a
    random order: later is higher), else in row order.  Returns the image and the true
    centres (drawing order), px."""
    grains = []
    for row in range(8):
        for col in range(8):
            x = 8 + col * 0.95 * D + (row % 2) * 0.45 * D + rng.uniform(-0.3, 0.3)
            y = 8 + row * 0.85 * D + rng.uniform(-0.3, 0.3)
            if rng.uniform() < 0.35:
                x += rng.uniform(-0.35, -0.15) * D
            grains.append((x, y, rng.uniform(0.8, 1.0)))
    if shuffle:
        grains = [grains[i] for i in rng.permutation(len(grains))]
    img = draw_discs(grains, R, shape, blur) + noise * rng.standard_normal(shape)
    return img, np.array([g[:2] for g in grains])
