table: "A.1"
title: MPJPE against the single ground truth (best of 100 samples, mode, deterministic) and view selection
paper: handflow
description: >-
  MPJPE (mm) against the one ground-truth pose of each test crop (annotation 0): HandFlowNet's best of 100 samples
  (per metric) and its mode f_v(0), and the deterministic stand-ins. View selection (6.4.8): on test frames seen by
  every camera, each view's ambiguity is the mean std of its samples; regret = the MPJPE of the chosen view minus
  the lowest MPJPE over the frame's views (mm), for the least ambiguous (best), the average and the most ambiguous
  (worst) view, and for stereo pairs ranked by the product of the two views' Gaussians.
rows:
  - name: HandFlowNet (best of 100)
    published_as: HandFlow
    overrides: {eval.select: best}
  - name: HandFlowNet (mode)
    published_as: HandFlow (Mode)
    overrides: {eval.select: mode}
  - name: Deterministic flow head, z = 0 (InterNet stand-in)
    published_as: InterNet
    overrides: {model.head: deterministic_flow}  # a Dirac: its best of 100 is its mode
  - name: Deterministic MLP head (Fan et al. stand-in)
    published_as: Fan et al.
    overrides: {model.head: deterministic_mlp}  # a Dirac: its best of 100 is its mode
  - name: InterShape
    published_only: true
    note: not re-implemented (needs ground-truth bone lengths); shown as published
  - name: View selection, best view
    overrides: {eval.select: mode, eval.view: best}
  - name: View selection, average view
    overrides: {eval.select: mode, eval.view: average}
  - name: View selection, worst view
    overrides: {eval.select: mode, eval.view: worst}
  - name: View selection, best stereo pair
    overrides: {eval.select: mode, eval.view: best_pair}
  - name: View selection, worst stereo pair
    overrides: {eval.select: mode, eval.view: worst_pair}
columns:
  - {key: mpjpe_global_mm, label: Global, unit: mm, better: lower, decimals: 1}
  - {key: mpjpe_rrr_mm, label: RRR, unit: mm, better: lower, decimals: 1}
  - {key: mpjpe_rr_mm, label: RR, unit: mm, better: lower, decimals: 1}
  - {key: regret_mm, label: Regret, unit: mm, better: lower, decimals: 1}
claims:
  - {kind: better, a: HandFlowNet (best of 100), b: [HandFlowNet (mode), "Deterministic flow head, z = 0 (InterNet stand-in)", "Deterministic MLP head (Fan et al. stand-in)"], column: Global, source: "A.11 (Table A.1): the best sample is significantly closer to the ground truth"}
  - {kind: better, a: HandFlowNet (best of 100), b: [HandFlowNet (mode), "Deterministic flow head, z = 0 (InterNet stand-in)", "Deterministic MLP head (Fan et al. stand-in)"], column: RRR, source: "A.11 (Table A.1)"}
  - {kind: less, a: "View selection, best view", b: ["View selection, average view"], column: Regret, text: "the least ambiguous view has a lower regret than the average view", source: "6.4.8: regret 3.1 mm (best) vs 10.7 mm (average)"}
  - {kind: less, a: "View selection, average view", b: ["View selection, worst view"], column: Regret, text: "the average view has a lower regret than the most ambiguous view", source: "6.4.8: 10.7 mm (average) vs 15.9 mm (worst)"}
  - {kind: less, a: "View selection, best stereo pair", b: ["View selection, worst stereo pair"], column: Regret, text: "the least ambiguous stereo pair has a lower regret than the most ambiguous one", source: "6.4.8 (Fig. 6.6): best and worst stereo pairs"}
figures:
  - {kind: bars}
  - {kind: image, row: "View selection, best stereo pair", artifact: view-selection, title: "Fig. 6.6-style: views and stereo pairs ranked by predicted ambiguity (first test frame, seed 0)"}
profiles:
  tiny:
    seeds: 1
    overrides:
      data: {image_px: 32, n_train_sequences: 1, n_test_sequences: 1, frames_per_sequence: 2, n_views: 2}
      multihands: {n_train: 2, n_test: 3}
      model: {width: 4, feat_dim: 16, flow_blocks: 2, flow_hidden: 16}
      train: {steps: 2, batch_size: 2}
      eval: {n_samples: 4}
  smoke:
    seeds: 1
    jobs: 2
    overrides:
      data: {image_px: 32, n_train_sequences: 2, n_test_sequences: 1, frames_per_sequence: 4, n_views: 4}
      multihands: {n_train: 4, n_test: 20}
      model: {width: 8, feat_dim: 64, flow_blocks: 4, flow_hidden: 64}
      train: {steps: 60, batch_size: 8, lr: 1.0e-3}
      eval: {n_samples: 20}
  full:
    # 3 seeds x 12 trained models (rows shared by the four tables train once), sized for ~60 min on 2 cores
    seeds: 3
    jobs: 2
    overrides:
      data: {image_px: 32, n_train_sequences: 32, n_test_sequences: 4, frames_per_sequence: 2, n_views: 8}
      multihands: {n_train: 4, n_test: 100}
      model: {width: 16, feat_dim: 128, flow_blocks: 4, flow_hidden: 128}
      train: {steps: 600, batch_size: 16, lr: 1.0e-3}
      eval: {n_samples: 100}
published:
  source: thesis Table A.1 (experiments/published/table-A.1.csv); regrets from the text of 6.4.8
  values:
    HandFlow: {Global: 22.8, RRR: 21.0, RR: 16.1}
    HandFlow (Mode): {Global: 51.4, RRR: 30.7, RR: 18.2}
    InterNet: {Global: 83.3, RRR: 29.1, RR: 19.4}
    Fan et al.: {Global: 81.7, RRR: 32.1, RR: 17.2}
    InterShape: {RRR: 33.7, RR: 18.7}
    View selection, best view: {Regret: 3.1}
    View selection, average view: {Regret: 10.7}
    View selection, worst view: {Regret: 15.9}
