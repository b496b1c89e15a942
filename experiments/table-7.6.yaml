table: "7.6"
title: HTML texture model evaluation (Fig. 7.6 / A.14) and personalization robustness (7.3.1, Fig. 7.9)
paper: html
description: >-
  Texture rows: the PCA of the synthetic scans' canonical textures (n = 2 x subjects textures, data seed = run seed)
  built with and without shading removal; Fig. 7.6's curves over every number of components k are logged and drawn
  below; the columns read them at k = 10 % of the n - 1 components, rounded (full: 10 of 101; smoke 2 of 23; tiny
  1 of 7): explained variance (compactness), generalization (leave-one-subject-out reconstruction MAD) and
  specificity (MAD of 200 model samples to the nearest training texture). Personalization rows (7.3.1): subjects the
  PCA never saw, each hand rendered (albedo only) with its canonical texture, Gaussian image noise (std 0.05) and
  random-coloured occluders over 15 % of the hand box, from a start mesh shifted 6 mm in the image plane; the model
  fit (silhouette ICP, partial texture, Tikhonov alpha of Eq. 7.6) against direct projection of the image onto the
  start mesh (its unset texels: the PCA mean). Completion: MAD over the whole atlas; Seen texels: MAD on the texels
  direct projection sets, against the held-out texture. The Tikhonov weight w_reg is chosen per seed on separate validation
  subjects (neither in the PCA nor scored): the w_reg of a grid 1e-3 .. 10 with the lowest validation completion MAD.
  All errors are mean absolute differences in [0, 1] colour units (x 255 for 8-bit). The thesis prints no numbers
  for these figures: the published columns read -, the claims carry the comparison.
rows:
  - name: HTML, with shading removal (w/ sr)
    overrides: {eval.kind: texture, texture.shading_removal: true}
  - name: HTML, without shading removal (w/o sr)
    overrides: {eval.kind: texture, texture.shading_removal: false}
  - name: Texture fit (HTML α, Tikhonov, Eq. 7.6)
    overrides: {eval.kind: personalize, personalize.method: fit}
  - name: Direct projection (no model)
    overrides: {eval.kind: personalize, personalize.method: direct}
columns:
  - {key: explained_variance, label: Explained variance, unit: "", better: higher, decimals: 3}
  - {key: generalization_mad, label: Generalization, unit: MAD, better: lower, decimals: 4}
  - {key: specificity_mad, label: Specificity, unit: MAD, better: lower, decimals: 4}
  - {key: completion_mad, label: Completion, unit: MAD, better: lower, decimals: 4}
  - {key: seen_mad, label: Seen texels, unit: MAD, better: lower, decimals: 4}
profiles:
  tiny:
    seeds: 1
    overrides:
      texture: {n_subjects: 4, texture_px: 16, components: 7}
      eval: {n_samples: 50}
      personalize: {n_val: 1, n_test: 1, image_px: 32}
  smoke:
    seeds: 1
    jobs: 2
    overrides:
      texture: {n_subjects: 12, texture_px: 32, components: 20}
      personalize: {n_val: 2, n_test: 3, image_px: 64}
  full:
    # NOT yet run. Sizing (one core, machine loaded, per seed): the curves of one texture model ~38 s CPU (both
    # models are needed by each texture row, computed once per seed via the cache), the personalization
    # experiment (10 validation + 20 scored images, both methods) ~17 s: ~5 CPU-min for 3 seeds, ~3 min on 2 cores
    seeds: 3
    jobs: 2
    overrides:
      texture: {n_subjects: 51, texture_px: 128, components: 20}
      personalize: {n_val: 5, n_test: 10, image_px: 128}
claims:
  - kind: better
    a: HTML, with shading removal (w/ sr)
    b: ["HTML, without shading removal (w/o sr)"]
    column: Explained variance
    text: with shading removal the first 10 % of the components explain more of the variance (compactness)
    source: "7.4.1: the version without shading removal performs worse compared to the one with shading removal (w/ sr) in all metrics"
  - kind: better
    a: HTML, with shading removal (w/ sr)
    b: ["HTML, without shading removal (w/o sr)"]
    column: Generalization
    text: with shading removal left-out subjects are reconstructed with a lower MAD (generalization)
    source: "7.4.1: the version without shading removal performs worse ... in all metrics ... the reconstruction of unseen test samples has a higher error"
  - kind: better
    a: HTML, with shading removal (w/ sr)
    b: ["HTML, without shading removal (w/o sr)"]
    column: Specificity
    text: with shading removal model samples are closer to a training texture (specificity)
    source: "7.4.1: the version without shading removal performs worse compared to the one with shading removal (w/ sr) in all metrics"
  - kind: monotone
    row: HTML, with shading removal (w/ sr)
    curve: generalization
    direction: decreasing
    text: the generalization error of the model with shading removal decreases monotonically with more components
    source: "7.4.1: the reconstruction error decreases monotonically for an increasing number of components for both of the two models"
  - kind: monotone
    row: HTML, without shading removal (w/o sr)
    curve: generalization
    direction: decreasing
    text: the generalization error of the model without shading removal decreases monotonically with more components
    source: "7.4.1: the reconstruction error decreases monotonically for an increasing number of components for both of the two models"
  - kind: better
    a: Texture fit (HTML α, Tikhonov, Eq. 7.6)
    b: ["Direct projection (no model)"]
    column: Completion
    text: from a noisy, occluded partial input the model fit recovers the complete texture with a lower error than direct projection
    source: "7.4.2: a plausible and complete texture is robustly estimated from noisy or partially corrupted input (Fig. 7.9)"
  - kind: better
    a: Texture fit (HTML α, Tikhonov, Eq. 7.6)
    b: ["Direct projection (no model)"]
    column: Seen texels
    text: even on the texels direct projection sees, the model fit is closer to the truth
    source: "7.4.2: a texture directly obtained by projecting the input image onto a mesh ... contains large misalignments and a significant amount of background pixels, and thus is severely corrupted"
figures:
  - kind: curves
    curve: compactness
    title: "Fig. 7.6 (left): compactness"
    rows: ["HTML, with shading removal (w/ sr)", "HTML, without shading removal (w/o sr)"]
    x_label: number of components k
    y_label: explained variance
  - kind: curves
    curve: generalization
    title: "Fig. 7.6 (middle): generalization (leave one subject out)"
    rows: ["HTML, with shading removal (w/ sr)", "HTML, without shading removal (w/o sr)"]
    x_label: number of components k
    y_label: MAD ([0, 1] colour units)
  - kind: curves
    curve: specificity
    title: "Fig. 7.6 (right): specificity"
    rows: ["HTML, with shading removal (w/ sr)", "HTML, without shading removal (w/o sr)"]
    x_label: number of components k
    y_label: MAD ([0, 1] colour units)
  - kind: image
    row: HTML, with shading removal (w/ sr)
    artifact: fig-7.6.png
    title: "Fig. 7.6-style picture (seed 0): both models, mean ± std over left-out subjects / samples"
  - kind: image
    row: HTML, with shading removal (w/ sr)
    artifact: components.png
    title: "Mean texture and first components, with shading removal (seed 0)"
  - kind: image
    row: HTML, without shading removal (w/o sr)
    artifact: components.png
    title: "A.14 / Fig. A.6: mean and first components without shading removal (seed 0)"
  - kind: image
    row: Texture fit (HTML α, Tikhonov, Eq. 7.6)
    artifact: fig-7.9.png
    title: "Fig. 7.9-style: noisy, occluded input; direct projection; model fit; held-out truth (seed 0)"
published:
  source: "thesis Fig. 7.6 and Fig. 7.9, curves and pictures only"
  none: true
