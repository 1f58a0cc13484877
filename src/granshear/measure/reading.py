"""Open a movie as a lazy sequence of 2-D grayscale frames.

Accepted inputs: a multi-page TIFF (read page by page with tifffile), a folder
of images (``.tif``/``.tiff``/``.png``/``.jpg``/``.bmp``, sorted by name), and
anything pims opens (e.g. Phantom ``.cine``).  Frames are read on demand, so a
movie larger than memory can be processed frame by frame; colour frames are
averaged over their channels.

Public API
----------
Movie
    The lazy frame sequence (``len``, indexing, iteration, context manager).
open_movie
    Open a path; unreadable or missing inputs raise :class:`InputDataError`.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import InputDataError

__all__ = ["Movie", "open_movie", "ACCEPTED"]

IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp")
ACCEPTED = ("a multi-page TIFF (.tif/.tiff), a folder of images "
            f"({'/'.join(IMAGE_SUFFIXES)}), or a movie pims can open (e.g. Phantom .cine)")


def _gray(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim == 3 and a.shape[-1] in (3, 4):  # colour: average RGB, drop alpha
        a = a[..., :3].mean(axis=-1)
    if a.ndim != 2:
        msg = f"frames must be 2-D grayscale or RGB images, got shape {a.shape}"
        raise InputDataError(msg)
    return a


class Movie:
    """A lazy, indexable sequence of frames.

    Do not build one directly; use :func:`open_movie`.  ``movie[i]`` reads
    frame ``i`` from disk; ``len(movie)`` is the number of frames; iterating
    streams the frames.  Attributes: ``path``, ``kind`` (``"tiff"``,
    ``"folder"``, ``"pims"`` or ``"array"``), ``frame_shape``, ``dtype``.
    """

    def __init__(self, path, kind, n_frames, reader, closer=None):
        self.path = None if path is None else Path(path)
        self.kind = kind
        self._n = int(n_frames)
        self._reader = reader
        self._closer = closer
        if self._n < 1:
            msg = f"movie {str(path)!r} holds no frames; expected {ACCEPTED}"
            raise InputDataError(msg)
        first = self[0]
        self.frame_shape = first.shape
        self.dtype = first.dtype

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i: int) -> np.ndarray:
        i = int(i)
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            msg = f"frame index {i} out of range for a movie of {self._n} frames"
            raise IndexError(msg)
        try:
            frame = _gray(self._reader(i))
        except InputDataError:
            raise
        except Exception as exc:  # a corrupt page, a truncated file ...
            msg = f"cannot read frame {i} of {str(self.path)!r}: {exc}"
            raise InputDataError(msg) from exc
        return self._checked(frame, i)

    def _checked(self, frame: np.ndarray, i: int) -> np.ndarray:
        """Every frame as the first: one size (a folder of 256x256 images with one
        200x180 one was tracked with exit 0), and finite if floating (NaN pixels made
        'fewer than 10 bright features; check --diameter')."""
        shape = getattr(self, "frame_shape", None)
        if shape is not None and frame.shape != shape:
            msg = (f"frame {i} of movie {str(self.path)!r} is {frame.shape[1]}x"
                   f"{frame.shape[0]} px, frame 0 {shape[1]}x{shape[0]} px: every frame of a "
                   "movie must have one size (crop or remove the odd frames)")
            raise InputDataError(msg)
        if not (np.issubdtype(frame.dtype, np.number) or frame.dtype == bool) or np.issubdtype(
                frame.dtype, np.complexfloating):  # complex pixels were an internal error
            msg = (f"movie {str(self.path)!r} has {frame.dtype} pixels; give a movie of real "
                   "intensities (integer or floating-point grey levels)")
            raise InputDataError(msg)
        if np.issubdtype(frame.dtype, np.floating) and not np.isfinite(frame.sum()):
            bad = int(np.count_nonzero(~np.isfinite(frame)))
            if bad:
                msg = (f"frame {i} of movie {str(self.path)!r} has {bad} NaN/inf pixel(s); "
                       "replace them (e.g. by 0) before tracking")
                raise InputDataError(msg)
        return frame

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(self._n):
            yield self[i]

    @property
    def nbytes(self) -> int:
        """Size of the whole movie in memory, were it loaded (it never is)."""
        return self._n * int(np.prod(self.frame_shape)) * np.dtype(self.dtype).itemsize

    def close(self) -> None:
        if self._closer is not None:
            self._closer()
            self._closer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        return (f"Movie({str(self.path)!r}, kind={self.kind!r}, n_frames={self._n}, "
                f"frame_shape={self.frame_shape}, dtype={self.dtype})")


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def _open_tiff(p: Path) -> Movie:
    import tifffile

    size = p.stat().st_size
    # tifffile logs (and skips) a page chain that points past the end of the file;
    # collect it here instead of letting it reach the user as a stray log line
    lg = logging.getLogger("tifffile")
    grab, propagate = _Collect(), lg.propagate
    lg.addHandler(grab)
    lg.propagate = False
    try:
        tf = tifffile.TiffFile(p)
        pages = tf.pages
        n = len(pages)
    finally:
        lg.removeHandler(grab)
        lg.propagate = propagate
    broken = [m for m in grab.messages if "offset" in m or "truncat" in m.lower()]
    end = 0
    if n:
        last = pages[n - 1]
        end = max((o + c for o, c in zip(last.dataoffsets, last.databytecounts)), default=0)
    if broken or end > size:
        tf.close()
        msg = (f"movie {str(p)!r} is truncated: the file ends at {size} bytes but its "
               f"{'page chain' if broken else 'last page'} points beyond "
               f"({n} complete page(s) readable); copy or export the movie again")
        raise InputDataError(msg)
    shape = tuple(pages[0].shape) if n else ()
    if n == 1 and len(shape) == 3 and shape[-1] not in (3, 4):
        tf.close()
        msg = (f"movie {str(p)!r} is one page of shape {shape}: {shape[0]} frames stored as "
               "the samples of one image (tifffile writes a 3- or 4-frame stack so)? Save "
               "one page per frame: tifffile.imwrite(path, frames, photometric='minisblack')")
        raise InputDataError(msg)
    return Movie(p, "tiff", n, lambda i: pages[i].asarray(), tf.close)


def _read_image(f: Path) -> np.ndarray:
    if f.suffix.lower() in (".tif", ".tiff"):
        import tifffile

        return tifffile.imread(f)
    from PIL import Image

    with Image.open(f) as im:
        return np.asarray(im)


def _open_folder(p: Path) -> Movie:
    files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES
                   and not f.name.startswith("."))
    if not files:
        msg = f"folder {str(p)!r} holds no images; expected {ACCEPTED}"
        raise InputDataError(msg)
    return Movie(p, "folder", len(files), lambda i: _read_image(files[i]))


def _open_pims(p: Path) -> Movie:
    import pims

    seq = pims.open(str(p))
    return Movie(p, "pims", len(seq), lambda i: np.asarray(seq[i]),
                 getattr(seq, "close", None))


def open_movie(source: str | os.PathLike | np.ndarray | Movie) -> Movie:
    """Open ``source`` as a lazy :class:`Movie`.

    ``source`` is a path (multi-page TIFF, folder of images, or any format
    pims opens), an in-memory array of shape ``(n_frames, ny, nx)``, or an
    already open :class:`Movie` (returned unchanged).

    Raises
    ------
    InputDataError
        If the path does not exist or cannot be read as a movie; the message
        names the path and the accepted formats.
    """
    if isinstance(source, Movie):
        return source
    if isinstance(source, np.ndarray):
        if source.ndim != 3:
            msg = f"an in-memory movie must have shape (n_frames, ny, nx), got {source.shape}"
            raise InputDataError(msg)
        return Movie(None, "array", source.shape[0], lambda i: source[i])
    p = Path(source)
    if not p.exists():
        if p.is_symlink():  # a dangling link or a loop: exists() follows it and fails
            msg = (f"movie {str(p)!r} is a symbolic link that cannot be followed (a loop or a "
                   "missing target); give the movie's real path")
            raise InputDataError(msg)
        msg = f"movie {str(p)!r} does not exist; expected {ACCEPTED}"
        raise InputDataError(msg)
    try:
        if p.is_dir():
            return _open_folder(p)
        if p.suffix.lower() in (".tif", ".tiff"):
            return _open_tiff(p)
        return _open_pims(p)
    except InputDataError:
        raise
    except Exception as exc:
        msg = f"cannot read movie {str(p)!r} ({type(exc).__name__}: {exc}); expected {ACCEPTED}"
        raise InputDataError(msg) from exc
