"""Track one movie to a file, or many movies at once through dask.

Every movie is read frame by frame (:mod:`granshear.measure.reading`), so a
task holds one frame per locating process plus the growing feature table,
never the whole movie: movies larger than memory are fine.  Many movies are
spread over a dask scheduler: the local multiprocessing scheduler by default,
or a ``dask.distributed`` cluster given by its address.

Public API
----------
track_to_file
    Track one movie and write its table and JSON sidecar (what
    ``granshear track`` does).
outputs_for
    Output paths ``<out_dir>/<stem>.tracks.<fmt>`` for a list of movies.
track_many
    Track many movies in parallel; returns one summary dict per movie.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import GranshearError, InvalidParameterError, ResumableError
from ..io import check_output, sidecar_path, write_sidecar

__all__ = ["track_to_file", "checkpoint_path", "settle_checkpoint", "outputs_for", "track_many"]


def checkpoint_path(output) -> Path:
    """The checkpoint folder of an output: ``<output>.checkpoint`` beside it."""
    p = Path(output)
    return p.with_name(p.name + ".checkpoint")


def settle_checkpoint(ckpt, *, existed: bool, work: str, what: str) -> str | None:
    """After an interrupted or failed run: what is kept in the checkpoint ``ckpt``.

    A folder this run created that holds no finished work (no file matching the
    glob ``work``: only a manifest, or nothing) is removed, and ``None`` returned:
    nothing is left behind.  Otherwise one clause for the user naming the folder,
    ``what`` it keeps, and how to resume or discard it.
    """
    import shutil

    ckpt = Path(ckpt)
    if not ckpt.is_dir():
        return None
    if not any(ckpt.glob(work)):
        if not existed:
            shutil.rmtree(ckpt, ignore_errors=True)
            return None
    return (f"{what} kept in {str(ckpt)!r}: rerun the same command with --resume to "
            "continue, or delete that folder to start again")


def track_to_file(movie, output, *, diameter: float, force: bool = False,
                  resume: bool = False, checkpoint: bool = True, **track_options) -> dict:
    """Track ``movie`` and write ``output`` (CSV/Parquet) and ``output.json``.

    ``track_options`` go to :func:`granshear.measure.tracking.track_movie`.
    With ``checkpoint`` the located chunks are kept in
    :func:`checkpoint_path` ``(output)`` while the run lasts, so that an
    interrupted run can be continued with ``resume=True``; the folder is
    removed once the table and its sidecar are written.  The movie is never
    modified.  Returns a small summary (paths, rows, link diagnostics).
    """
    import shutil
    import time

    from .tracking import table_format, track_movie, write_tracks, write_tracks_chunked

    table_format(output)
    check_output(output, force=force, name="tracks")
    check_output(sidecar_path(output), force=force, name="sidecar")
    ckpt = checkpoint_path(output) if checkpoint else None
    from .quality import assess_tracks  # raises on a movie without grains, before writing

    existed = ckpt is not None and ckpt.exists()
    try:
        # with chunk files on disk only the link columns are held, the rest is
        # joined back chunk by chunk as the table is written; the order along tracks
        # re-refines every frame from the whole table, so it holds every column
        lean = ckpt is not None and not track_options.get("order_along_tracks", False)
        res = track_movie(movie, diameter, checkpoint=ckpt, resume=resume, lean=lean,
                          **track_options)
        quality = assess_tracks(res.tracks, res.parameters, res.diagnostics,
                                center_from_steps=res.center_from_steps)
    except GranshearError as exc:
        # a verdict on the input or the parameters: resuming would only repeat it, so the
        # located chunks are not kept (an interruption or an OSError keeps them)
        if (ckpt is not None and ckpt.is_dir() and not existed  # only what this call made
                and not isinstance(exc, ResumableError)):
            shutil.rmtree(ckpt, ignore_errors=True)
        raise
    t0 = time.perf_counter()
    files = res.diagnostics["chunks"].pop("files", None)
    if files is None:
        write_tracks(res.tracks, output, force=force)
    else:
        write_tracks_chunked(res.tracks, files, output, force=force)
    res.diagnostics["timing_s"]["write"] = time.perf_counter() - t0
    diag = {k: v for k, v in res.diagnostics.items() if k != "history"}
    diag["history"] = res.diagnostics.get("history", [])
    warnings = []
    if res.link is not None and not res.link.success:
        warnings.append(res.link.message)
    if res.diagnostics.get("fraction_linked", 1.0) < 0.8:
        warnings.append(f"only {res.diagnostics['fraction_linked']:.0%} of the grains were "
                        "linked to the next frame")
    warnings += quality
    params = dict(res.parameters)
    params["output_format"] = table_format(output)
    write_sidecar(output, command="track", parameters=params, diagnostics=diag,
                  warnings=warnings, force=force)
    if ckpt is not None:
        shutil.rmtree(ckpt, ignore_errors=True)
    return {"movie": str(movie), "output": str(output), "ok": True,
            "n_rows": int(res.diagnostics["n_features"] if res.tracks is None
                          else len(res.tracks)),
            "fraction_linked": res.diagnostics.get("fraction_linked"),
            "refine_choice": res.diagnostics.get("refine_choice"),
            "warnings": warnings}


def outputs_for(movies, out_dir, *, suffix: str = "parquet") -> list[Path]:
    """``<out_dir>/<movie stem>.tracks.<suffix>`` per movie; refuses duplicate stems."""
    out_dir = Path(out_dir)
    outs = [out_dir / f"{Path(m).stem}.tracks.{suffix}" for m in movies]
    if len(set(outs)) != len(outs):
        msg = "two movies share a file stem, so their outputs would collide; rename one"
        raise InvalidParameterError(msg)
    return outs


def _task(movie, output, diameter, force, options):
    try:
        return track_to_file(movie, output, diameter=diameter, force=force, **options)
    except GranshearError as exc:  # report, keep the other movies going
        return {"movie": str(movie), "output": str(output), "ok": False,
                "error": f"{type(exc).__name__}: {exc}"}


def track_many(movies, outputs, *, diameter: float, force: bool = False,
               scheduler: str | None = None, workers: int | None = None,
               progress: bool = True, **track_options) -> list[dict]:
    """Track many movies through dask, one task per movie.

    Parameters
    ----------
    movies, outputs : sequences of paths, same length
    diameter : float
        Grain image diameter, px.
    scheduler : str, optional
        Address of a ``dask.distributed`` scheduler (``"tcp://host:8786"``);
        ``None`` uses dask's local process pool, ``"synchronous"`` or
        ``"threads"`` a local scheduler of that name.
    workers : int, optional
        Local worker count (default: CPUs).
    progress : bool
        dask progress bar on stderr (local schedulers); the tasks themselves
        show none (their bars would interleave).

    Returns
    -------
    list of dict
        One summary per movie (``ok`` false with ``error`` when it failed).
    """
    import dask

    movies = [os.fspath(m) for m in movies]
    outputs = [os.fspath(o) for o in outputs]
    if len(movies) != len(outputs):
        msg = f"got {len(movies)} movies but {len(outputs)} outputs"
        raise InvalidParameterError(msg)
    for o in outputs:  # refuse before spending any time
        check_output(o, force=force, name="tracks")
    track_options = dict(track_options, progress=False)
    tasks = [dask.delayed(_task, pure=False)(m, o, diameter, force, track_options)
             for m, o in zip(movies, outputs)]
    if scheduler in (None, "processes", "threads", "synchronous"):
        kw = {"scheduler": scheduler or "processes"}
        if workers:
            kw["num_workers"] = int(workers)
        if progress:
            import sys

            from dask.diagnostics import ProgressBar

            with ProgressBar(out=sys.stderr):
                return list(dask.compute(*tasks, **kw))
        return list(dask.compute(*tasks, **kw))
    from dask.distributed import Client

    with Client(scheduler) as client:
        return list(client.compute(tasks, sync=True))
