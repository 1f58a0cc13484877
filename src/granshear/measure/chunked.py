"""Locate one long movie in frame chunks: in parallel, checkpointed, resumable.

The movie is split into chunks of ``chunk_frames`` consecutive frames.  Each
chunk is located by a worker that opens the movie itself and reads one frame
at a time, so a worker holds one frame and its chunk's features, never the
movie; the workers are local processes or the workers of a dask.distributed
cluster (which must see the movie and the checkpoint folder at the same
paths).  Locating a frame does not depend on any other frame, so the joined
chunks are exactly the features of a serial run, and the linker (each frame
pair solved on its own, :mod:`granshear.measure.linking`) then links across
the chunk boundaries as it links inside the chunks.

Checkpoints: with a ``checkpoint`` folder, every located chunk is written
there atomically as ``chunk-<first>-<end>.parquet``, beside a
``manifest.json`` that records the parameters and the identity of the input
(path, size, modification time, frame count, shape, dtype, and a hash of the
first and last frames).  After Ctrl-C, a crash or a killed worker, calling
again with ``resume=True`` locates only the missing chunks; a manifest that
differs (other parameters, another or a modified movie) is refused.

Public API
----------
movie_identity
    What identifies the input of a checkpoint.
locate_chunked
    Locate every frame in chunks -> (features, info).
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import logging
import os
import threading
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError, ResumableError
from .locate import LocateParameters, _locate_one, _quiet_worker_signals
from .progress import progress_bar
from .reading import Movie, open_movie

__all__ = ["movie_identity", "locate_chunked", "MANIFEST"]

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
_COLUMNS = ["x", "y", "mass", "size", "ecc", "signal", "raw_mass", "ep", "frame"]


def movie_identity(movie: Movie) -> dict:
    """Path, size, modification time, frame count, shape, dtype and first/last-frame hash."""
    h = hashlib.sha256()
    for i in sorted({0, len(movie) - 1}):
        h.update(np.ascontiguousarray(movie[i]).tobytes())
    ident = {"n_frames": len(movie), "frame_shape": list(movie.frame_shape),
             "dtype": str(movie.dtype), "frames_sha256": h.hexdigest()}
    if movie.path is not None:
        p = movie.path.resolve()
        files = sorted(p.iterdir()) if p.is_dir() else [p]
        st = [f.stat() for f in files]
        ident.update({"path": str(p), "bytes": int(sum(s.st_size for s in st)),
                      "mtime_ns": int(max(s.st_mtime_ns for s in st))})
    return ident


# ------------------------------------------------------------------ the worker side
_OPEN: dict[tuple, Movie] = {}


def _worker_movie(path) -> Movie:
    """The movie opened once per worker process and thread (kept open for its next chunks).

    Keyed by process and thread id (a forked worker must never share its parent's open
    file, nor two threads of one dask worker one file: two readers seeking one
    descriptor read each other's frames) and by the file's size and modification time
    (a rewritten movie is opened again).
    """
    if isinstance(path, Movie):
        return path
    st = os.stat(path)
    key = (os.getpid(), threading.get_ident(), path, st.st_size, st.st_mtime_ns)
    if key not in _OPEN:
        _OPEN[key] = open_movie(path)
    return _OPEN[key]


def _write_atomic_parquet(df: pd.DataFrame, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    from ..io import named_os_error

    try:
        df.to_parquet(tmp, index=False)
        os.replace(tmp, path)
    except OSError as exc:
        raise named_os_error(exc, path, "checkpoint chunk") from exc
    finally:
        if tmp.exists():
            tmp.unlink()


def _locate_chunk(source, first: int, end: int, kw: dict, out: str | None, frames=None,
                  refine=None):
    """Locate frames ``first .. end - 1`` (trackpy ``kw``, then the ``refine`` arguments of
    :func:`granshear.measure.refine.refine_positions`); write them to ``out`` or return them."""
    movie = None if frames is not None else _worker_movie(source)
    parts = []
    for k, t in enumerate(range(first, end)):
        f = _locate_one(frames[k] if frames is not None else movie[t], t, kw, refine)
        if len(f):
            parts.append(f)
    df = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(
        {c: np.array([], dtype=np.int64 if c == "frame" else float) for c in _COLUMNS})
    df["frame"] = df["frame"].astype(np.int64)
    if out is None:
        return first, end, df
    _write_atomic_parquet(df, Path(out))
    return first, end, None


# ------------------------------------------------------------------ checkpoints
def _chunk_name(first: int, end: int) -> str:
    return f"chunk-{first:09d}-{end:09d}.parquet"


def _open_checkpoint(folder: Path, manifest: dict, resume: bool) -> set[str]:
    """Create or check the checkpoint folder; the names of the chunks already done."""
    from ..io import check_checkpoint, create_checkpoint

    if check_checkpoint(folder, manifest, resume=resume, name=MANIFEST):
        return {p.name for p in folder.glob("chunk-*.parquet")}
    create_checkpoint(folder, manifest, name=MANIFEST)
    return set()


def locate_chunked(movie, params: LocateParameters, *, chunk_frames: int = 100,
                   workers: int = 1, scheduler: str | None = None, checkpoint=None,
                   resume: bool = False, manifest_extra: dict | None = None,
                   progress: bool = True, columns=None,
                   collect: bool = True) -> tuple[pd.DataFrame | None, dict]:
    """Locate every frame of ``movie`` in chunks of ``chunk_frames`` frames.

    Parameters
    ----------
    movie : Movie, path or array
    params : LocateParameters
    chunk_frames : int
        Frames per chunk (a worker's memory is one frame plus the features of
        one chunk).
    workers : int
        Local worker processes (1: in this process).
    scheduler : str, optional
        Address of a dask.distributed scheduler; its workers locate the chunks
        (``workers`` is then ignored).  They must see the movie's path, and
        the checkpoint folder if any.
    checkpoint : path, optional
        Folder for the per-chunk checkpoints (created; see the module notes).
    resume : bool
        Continue from an existing ``checkpoint`` folder.
    manifest_extra : dict, optional
        More parameters that a resumed run must share (JSON-serialisable).
    progress : bool
        Progress on stderr (frames located).
    columns : list of str, optional
        Return only these columns (``frame`` always), plus ``_row``: the row of
        each feature in its chunk's file (int32), so that the other columns can
        be read back chunk by chunk later (needs ``checkpoint``).  The main
        process then holds 44 B per feature for ``x, y, mass, size`` instead of
        the ~80 B of all nine columns.
    collect : bool
        False: locate only, and return no table (``features`` is None): the
        chunk files, listed in ``info["files"]``, are the result (needs
        ``checkpoint``; :class:`granshear.measure.streamlink.ChunkFileSource`
        reads them).

    Returns
    -------
    features : DataFrame
        As :func:`granshear.measure.locate.locate_frames` returns it: trackpy's
        columns, sorted by ``frame``, ``y``, ``x``; px.
    info : dict
        ``n_chunks``, ``chunk_frames``, ``chunks_resumed``, ``workers``,
        ``scheduler``; with ``columns``, ``files``: ``(first, end, path)`` of
        every chunk.
    """
    chunk_frames = int(chunk_frames)
    if chunk_frames < 1:
        msg = f"chunk_frames must be >= 1, got {chunk_frames}"
        raise InvalidParameterError(msg)
    workers = int(workers)
    if workers < 1:
        msg = f"workers must be >= 1, got {workers}"
        raise InvalidParameterError(msg)
    if (columns is not None or not collect) and checkpoint is None:
        msg = "columns needs a checkpoint folder (the other columns stay in its chunk files)"
        raise InvalidParameterError(msg)
    movie = open_movie(movie)
    n = len(movie)
    kw = params.trackpy_kwargs()
    refine = params.refine_kwargs()
    bounds = [(a, min(a + chunk_frames, n)) for a in range(0, n, chunk_frames)]
    folder = None if checkpoint is None else Path(checkpoint)
    done: set[str] = set()
    if folder is not None:
        from dataclasses import asdict

        manifest = {"format": 1, "input": movie_identity(movie), "locate": asdict(params),
                    "chunk_frames": chunk_frames, "parameters": manifest_extra or {}}
        manifest = json.loads(json.dumps(manifest))  # as it reads back (tuples -> lists)
        done = _open_checkpoint(folder, manifest, resume)
    todo = [(a, b) for a, b in bounds if _chunk_name(a, b) not in done]
    resumed = len(bounds) - len(todo)
    if resumed:
        log.info("resuming: %d of %d chunks already located", resumed, len(bounds))
    in_memory: dict[int, pd.DataFrame] = {}
    source = None if movie.path is None else str(movie.path)

    def out_of(a, b):
        return None if folder is None else str(folder / _chunk_name(a, b))

    with progress_bar(n, "locate", "frame", enabled=progress) as bar:
        bar.update(sum(b - a for a, b in bounds) - sum(b - a for a, b in todo))
        if scheduler is not None:
            _run_distributed(scheduler, todo, source, kw, out_of, movie, in_memory, bar, refine)
        elif workers == 1 or len(todo) <= 1:
            for a, b in todo:
                _, _, df = _locate_chunk(movie, a, b, kw, out_of(a, b), refine=refine)
                if df is not None:
                    in_memory[a] = df
                bar.update(b - a)
        else:
            _run_pool(workers, todo, source, kw, out_of, movie, in_memory, bar, refine)
    info = {"n_chunks": len(bounds), "chunk_frames": chunk_frames, "chunks_resumed": resumed,
            "workers": workers if scheduler is None else None, "scheduler": scheduler}
    if columns is not None or not collect:
        info["files"] = [(a, b, str(folder / _chunk_name(a, b))) for a, b in bounds]
    if not collect:
        return None, info
    parts = []
    cols = None if columns is None else list(dict.fromkeys([*columns, "frame"]))
    for a, b in bounds:
        df = in_memory.pop(a, None)
        if df is None:
            df = pd.read_parquet(folder / _chunk_name(a, b), columns=cols)
        if cols is not None:
            df = df[cols].assign(_row=np.arange(len(df), dtype=np.int32))
        if len(df):
            parts.append(df)
    if not parts:
        raise no_grains_error(params)
    f = pd.concat(parts, ignore_index=True)
    del parts
    f = f.sort_values(["frame", "y", "x"], ignore_index=True)
    f["frame"] = f["frame"].astype(np.int64)
    return f, info


def no_grains_error(params: LocateParameters) -> InputDataError:
    """The error of a movie in which no frame has a grain."""
    msg = ("no grains located in any frame; check --diameter "
           f"({params.grain_image_diameter:g} px) and --minmass ({params.minmass:g})")
    return InputDataError(msg)


def _run_pool(workers, todo, source, kw, out_of, movie, in_memory, bar, refine):
    """Chunks on local processes; a dead worker stops the run (resume continues it)."""
    from concurrent.futures.process import BrokenProcessPool

    with cf.ProcessPoolExecutor(max_workers=workers, initializer=_quiet_worker_signals) as pool:
        futs = {}
        queue = list(todo)
        # at most two chunks per worker in flight: an in-memory movie's frames
        # are sent with the task, and they should not all be pending at once
        window = 2 * workers

        def submit():
            while queue and len([f for f in futs if not f.done()]) < window:
                a, b = queue.pop(0)
                fr = [movie[t] for t in range(a, b)] if source is None else None
                fut = pool.submit(_locate_chunk, source, a, b, kw, out_of(a, b), fr, refine)
                futs[fut] = (a, b)

        try:
            submit()
            pending = set(futs)
            while pending:
                done, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    a, b, df = fut.result()
                    if df is not None:
                        in_memory[a] = df
                    bar.update(b - a)
                before = set(futs)
                submit()
                pending |= set(futs) - before
        except BrokenProcessPool as exc:
            msg = ("a locating worker process died (killed, or out of memory); the chunks "
                   "located so far are kept: rerun the same command with --resume")
            raise ResumableError(msg) from exc
        except BaseException:
            for fut in futs:
                fut.cancel()
            raise


def _run_distributed(address, todo, source, kw, out_of, movie, in_memory, bar, refine=None):
    """Chunks on a dask.distributed cluster (a lost worker's chunk is re-run by dask)."""
    from dask.distributed import Client, as_completed

    with Client(address) as client:
        futs = []
        for a, b in todo:
            fr = [movie[t] for t in range(a, b)] if source is None else None
            futs.append(client.submit(_locate_chunk, source, a, b, kw, out_of(a, b), fr, refine,
                                      pure=False, key=f"granshear-locate-{a}-{b}-{os.getpid()}"))
        try:
            for fut in as_completed(futs):
                a, b, df = fut.result()
                if df is not None:
                    in_memory[a] = df
                bar.update(b - a)
        except BaseException:
            client.cancel(futs)
            raise
