"""Chapter 5 (``rgb2hands``): two interacting hands from monocular RGB by model fitting (Table 5.2).

A multi-task U-Net predicts segmentation, dense matching, 2-D keypoint heatmaps, intra-hand relative depth and the
inter-hand distance from the full frame (5.4); a batched Levenberg-Marquardt fitter turns them into two MANO-format
hands per frame (5.3, weights A.5). Modules read like the chapter: :mod:`.frames` (the data contract),
:mod:`.synthetic` / :mod:`.reallike` (training and test data, 5.5, A.3-A.4), :mod:`.network` / :mod:`.module`
(5.4), :mod:`.energies` / :mod:`.fitter` (5.3, A.6), :mod:`.baselines` (5.6.3), :mod:`.experiment` (``run_row``).
"""
