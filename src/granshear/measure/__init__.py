"""Measurement: movie -> grains -> tracks -> profiles; synthetic experiments.

Modules
-------
synthetic
    Synthetic Couette-cell movies with exact ground truth
    (:func:`~granshear.measure.synthetic.make_movie`).
reading
    Lazy frame sequences from TIFF stacks, image folders and pims formats
    (:func:`~granshear.measure.reading.open_movie`).
locate
    Grain positions: trackpy bandpass + centroid, parameters derived from the
    grain diameter (:func:`~granshear.measure.locate.locate_frames`).
pixelnoise
    A frame's pixel-noise RMS, quantization-aware on integer (8-16 bit) frames
    (:func:`~granshear.measure.pixelnoise.pixel_noise_sigma`).
flowfield
    Mean flow, cell geometry and per-frame speed estimated before linking
    (:func:`~granshear.measure.flowfield.estimate_geometry`).
tracking
    Flow-predicted linking and the movie -> tracks wrapper
    (:func:`~granshear.measure.tracking.track_movie`,
    :func:`~granshear.measure.tracking.link_flow`).
choice
    ``--refine auto``: ``fit`` or ``occlusion`` chosen from the two refinements' steps
    (:func:`~granshear.measure.choice.choose_refinement`).
streamlink
    The flow-predicted link over a stream of frame windows (an in-memory table or
    the chunk files of a checkpointed run), memory bounded by a window
    (:func:`~granshear.measure.streamlink.link_stream`).
profiles_stream
    The profiles of a long frame-sorted track file read in windows of frames,
    checkpointed (:func:`~granshear.measure.profiles_stream.profiles_of_file`).
exposure
    The steps of exposure-averaged positions and their inversion for the true
    fluctuations from the known exposure
    (:func:`~granshear.measure.exposure.exposure_profiles`).
static_noise
    The outer wall's glued grains, at rest, as the profiles' locating-noise reference
    (:func:`~granshear.measure.static_noise.static_wall_noise`,
    ``compute_profiles(noise_source="static")``).
calibrate
    The fixed light's offset of the located spots from the grains' centres, from
    two stills under the light and the light turned by 180 degrees
    (:func:`~granshear.measure.calibrate.measure_light_offset`).
batch
    Many movies at once through dask (:func:`~granshear.measure.batch.track_many`).
cli
    The ``granshear track`` / ``track-batch`` subcommands (and ``profiles``,
    ``force`` when those stages are installed).

Submodules are imported on demand so that ``import granshear.measure`` does
not require trackpy.
"""

__all__ = ["synthetic", "reading", "locate", "flowfield", "tracking", "batch", "cli"]
