table: "A.2"
title: FreiHAND-style evaluation of the photometric loss (HTML)
paper: html
description: >-
  A ResNet-34-style regressor (written here, small width) of shape, pose and HTML texture coefficients, trained on
  synthetic FreiHAND-like images of one right hand with 2-D / 3-D keypoint losses and L2 priors, with and without
  the self-supervised photometric loss of Eq. 7.7 (the textured hand layer rendered under one fixed point light
  against the image, on the hand mask). The texture model is the PCA of the synthetic scans after shading removal.
  Scores as FreiHAND's evaluation computes them: Procrustes with scale, keypoint (KP) and mesh errors in cm, AUC of
  the PCK over 0-5 cm, F-scores at 5 and 15 mm. The other methods of the thesis's table are shown as published
  (not re-implemented).
rows:
  - name: Zimmermann et al. (2019)
    published_only: true
    note: not re-implemented (MANO fitting baseline of the FreiHAND paper); shown as published
  - name: Boukhayma et al. (2019)
    published_only: true
    note: not re-implemented; shown as published
  - name: Hasson et al. (2019)
    published_only: true
    note: not re-implemented; shown as published
  - name: Regressor, keypoint losses + priors (w/o photometric)
    published_as: w/o Photometric
    overrides: {loss.photometric: 0}
  - name: Regressor + photometric loss (HTML)
    published_as: Proposed
columns:
  - {key: kp_error_cm, label: KP Error, unit: cm, better: lower, decimals: 2}
  - {key: kp_auc, label: KP AUC, unit: "", better: higher, decimals: 3}
  - {key: mesh_error_cm, label: Mesh Error, unit: cm, better: lower, decimals: 2}
  - {key: mesh_auc, label: Mesh AUC, unit: "", better: higher, decimals: 3}
  - {key: f_at_5mm, label: F@5mm, unit: "", better: higher, decimals: 3}
  - {key: f_at_15mm, label: F@15mm, unit: "", better: higher, decimals: 3}
profiles:
  tiny:
    seeds: 1
    overrides:
      data: {image_px: 32, n_train: 8, n_test: 4}
      texture: {n_subjects: 4, texture_px: 16, components: 4}
      model: {width: 4, blocks: [1, 1, 1, 1]}
      train: {steps: 2, batch_size: 2}
  smoke:
    seeds: 1
    jobs: 2
    overrides:
      data: {image_px: 64, n_train: 64, n_test: 32}
      texture: {n_subjects: 12, texture_px: 32, components: 10}
      model: {width: 8, blocks: [1, 1, 1, 1]}
      train: {steps: 40, batch_size: 8}
  full:
    # run at 4000 steps: ~30 min wall on 2 cores (2000 steps: 14 min, training loss still falling)
    seeds: 3
    jobs: 2
    overrides:
      data: {image_px: 64, n_train: 2048, n_test: 256}
      texture: {n_subjects: 51, texture_px: 32, components: 20}
      model: {width: 8}
      train: {steps: 4000, batch_size: 16}  # 31 epochs of 2048 images (A.13: 200 epochs of 32,560); 2000 steps had not converged
claims:
  - {kind: less, a: Regressor + photometric loss (HTML), b: ["Regressor, keypoint losses + priors (w/o photometric)"], column: KP Error, factor: 1.02, text: "the photometric loss gives an equal or better keypoint error (<= 1.02 x without it)", source: "7.4 / A.13: MAKE 1.11 cm with vs 1.14 cm without the photometric loss"}
  - {kind: less, a: Regressor + photometric loss (HTML), b: ["Regressor, keypoint losses + priors (w/o photometric)"], column: Mesh Error, factor: 1.02, text: "the photometric loss gives an equal or better mesh error (<= 1.02 x without it)", source: "7.4 / A.13: MAVE 1.10 cm with vs 1.14 cm without the photometric loss"}
published:
  source: thesis Table A.2 (experiments/published/table-A.2.csv)
  values:
    Zimmermann et al. (2019): {KP Error: 1.10, KP AUC: 0.783, Mesh Error: 1.09, Mesh AUC: 0.783, F@5mm: 0.516, F@15mm: 0.934}
    Boukhayma et al. (2019): {KP Error: 3.50, KP AUC: 0.351, Mesh Error: 1.32, Mesh AUC: 0.738, F@5mm: 0.427, F@15mm: 0.895}
    Hasson et al. (2019): {KP Error: 1.33, KP AUC: 0.737, Mesh Error: 1.33, Mesh AUC: 0.736, F@5mm: 0.429, F@15mm: 0.907}
    w/o Photometric: {KP Error: 1.14, KP AUC: 0.774, Mesh Error: 1.14, Mesh AUC: 0.774, F@5mm: 0.499, F@15mm: 0.925}
    Proposed: {KP Error: 1.11, KP AUC: 0.781, Mesh Error: 1.10, Mesh AUC: 0.781, F@5mm: 0.508, F@15mm: 0.930}
