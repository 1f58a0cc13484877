"""Measurement: movie -> grains -> tracks -> profiles; synthetic experiments.

Modules
-------
synthetic
    Synthetic Couette-cell movies with exact ground truth
    (:func:`~granshear.measure.synthetic.make_movie`).
reading
    Lazy frame sequences from TIFF stacks, image folders and pims formats
    (:func:`~granshear.measure.reading.open_movie`).
tracking
    Locate grains (trackpy bandpass + centroid) and link them with a
    flow-predicted linker (:func:`~granshear.measure.tracking.track_movie`,
    :func:`~granshear.measure.tracking.link_flow`).
batch
    Many movies at once through dask (:func:`~granshear.measure.batch.track_many`).
cli
    The ``granshear track`` / ``track-batch`` subcommands (and ``profiles``,
    ``force`` when those stages are installed).

Submodules are imported on demand so that ``import granshear.measure`` does
not require trackpy.
"""

__all__ = ["synthetic", "reading", "tracking", "batch", "cli"]
