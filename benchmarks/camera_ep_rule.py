"""The locator's error estimate ``ep``: which error model, decided by a rule.

THE RULE (written and committed by ep22 at 19:55 UTC of session 22, before any of the
three new error models below had been computed on a movie frame, and before the fresh
cameras Q1-Q4 of /work/runs22/Q were opened; docs/validation.md Sec. 10 (m)).

What was known when it was written.  ``benchmarks/camera_ep_misfit.py`` on the
occlusion tracks of L, R16, H1-H9 at about 1 tau (old ``ep`` only): the noise that
reaches a step, var(e1 - e0), over what the ``ep`` correction assumes, ep0^2 + ep1^2,
is 0.86-1.52 in the slowest bin (6.5 d) and 1.1-4.9 in the fastest ones; a grain's error
in one frame is 3-14 times ep^2, but 62-91 % of it is kept from one frame to the next and
cancels in a step.  On synthetic spots (``/tmp/ep22/synth4.py``, the tests' spots, 150
noise draws): the old ``"frame"`` model reports 1.09-1.28 times the true scatter for white
and Poisson noise on isolated, touching and partly hidden grains, sharp and blurred
(1.3 px) alike; ``"sandwich"`` and ``"local_sandwich"`` 0.88-1.16 (partly hidden and
blurred: every model 0.5-1.7, the hidden grain's centre biased by 0.5 px, a model error).
The camera settings of Q1-Q4 were seen in the lead's queue script (/work/runs22/qcams.sh)
before this was written; no frame, track or number of theirs.

Candidates: ``error_model`` of :func:`granshear.measure.occlusion.refine_occluded` in
{``"local"``, ``"sandwich"``, ``"local_sandwich"``} (:mod:`granshear.measure.spot_error`;
lag window ``ceil(fit_radius / 2)`` px), against the current ``"frame"``.  Positions are
unchanged by the error model (only ``ep`` differs).

Stage 1, selection (known movies L at stride 5, R16 and H1-H9 at stride 2, about 1 tau):
per movie, 24 frame pairs ``(f, f + stride)`` with ``f`` evenly spaced over the movie,
each frame located as ``track_movie(refine="occlusion")`` locates it (the movie's own
locate parameters from its sample frames, the sidecar's walls), all four error models
from the same fit.  Features matched to the truth (``camera_paired.match_features``, the
median offset of the 48 frames); a step = one true grain matched in both frames; ends with
an ``ep`` above 0.1 d or not finite left out (``max_ep``), per model.  In the bins 4.5,
5.5 and 6.5 d (the true midpoint; where the ``ep`` correction decides the fluctuations),
for the radial and the along-flow components, ``R`` = var(e1 - e0) / mean(ep0^2 +
ep1^2).  Score ``S`` = sqrt(mean of (ln R)^2) over the 11 movies x 3 bins x 2 components.
The candidate with the smallest ``S`` goes on only if its ``S`` is smaller than that of
``"frame"``; otherwise nothing is adopted.

Stage 2, the pipeline (known; re-locating costs about 5 min of CPU per movie, so three):
H1 (12 px/d, blur 1.3 px: ``ep`` short), H2 (8 px/d: ``ep`` over) and H4 (10 px/d, blur
1.0 px), every frame re-located with the stage-1 winner; the old occlusion tracks with
``ep`` replaced (features joined on frame and position, which must agree exactly for
every feature).  ``compare_camera`` (stride 2, ``noise_source="ep"``, ``min_steps`` 1000,
``n_boot`` 50, the sidecar's geometry) with the old and with the new ``ep``.  ``E`` = the
largest |camera / truth - 1| of ``dv_par`` and ``dv_perp`` over the checked bins of the
three movies (unresolved: 100 %), ``mean`` their mean.  Passes if ``E`` and ``mean`` are
both smaller with the new ``ep`` and neither of rule 3's mean-velocity exclusions
(``camera_pipeline_rule3._v_exclusions``, the old ``ep`` as the default) puts it out.

Stage 3, blind (Q1-Q4, the lead's fresh cameras of a fresh run, their occlusion tracks,
at the stride closest to 1 tau): as stage 2, in the order Q1, Q2, Q3, Q4 as far as the
CPU budget allows (at least two).  The winner is ADOPTED (it becomes the default
``error_model`` of ``refine_occluded``, i.e. the pipeline's ``ep`` with ``--refine
occlusion`` / ``auto``) only if stage 2 passed and on the Q movies measured ``E`` and
``mean`` are both not larger with the new ``ep`` and the mean-velocity exclusions do not
put it out.  Otherwise ``"frame"`` stays the default and the new models are an option.
Whatever stage 3 says is reported; nothing is retuned after Q is seen.

    python benchmarks/camera_ep_rule.py sample OUT_DIR LABEL:MOVIE:STRIDE ...     # stage 1
    python benchmarks/camera_ep_rule.py relocate MOVIE TRACKS OUT                  # all models
    python benchmarks/camera_ep_rule.py pipeline OUT_DIR STAGE MODEL LABEL:MOVIE:TRACKS:NEW:STRIDE ...
"""
