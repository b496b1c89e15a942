table: "6.1"
title: MPJPE of deterministic regressors against the closest and the farthest MultiHands annotation
paper: handflow
description: >-
  Synthetic InterHand-like crops of two interacting hands, each with MultiHands plausible annotations (6.3, A.8:
  the ground truth plus annotations re-articulated on occluded joints and shifted in depth within the image-consistent
  range). A deterministic prediction is scored against its closest and its farthest plausible annotation per image:
  Global (no alignment), RRR (right-root aligned) and RR* (root-relative over occluded joints only), mm. The two
  deterministic rows stand in for InterNet and Fan et al. (re-implemented as HandFlowNet's encoder with a
  deterministic head, named for what they are). Rows shared with Tables 6.2 and A.1 train once.
rows:
  - name: Deterministic flow head, z = 0 (InterNet stand-in), closest
    published_as: InterNet (min)
    overrides: {model.head: deterministic_flow, eval.annotation: closest}
  - name: Deterministic flow head, z = 0 (InterNet stand-in), farthest
    published_as: InterNet (max)
    overrides: {model.head: deterministic_flow, eval.annotation: farthest}
  - name: Deterministic MLP head (Fan et al. stand-in), closest
    published_as: Fan et al. (min)
    overrides: {model.head: deterministic_mlp, eval.annotation: closest}
  - name: Deterministic MLP head (Fan et al. stand-in), farthest
    published_as: Fan et al. (max)
    overrides: {model.head: deterministic_mlp, eval.annotation: farthest}
columns:
  - {key: ann_global_mm, label: Global, unit: mm, better: lower, decimals: 1}
  - {key: ann_rrr_mm, label: RRR, unit: mm, better: lower, decimals: 1}
  - {key: ann_rr_occluded_mm, label: RR*, unit: mm, better: lower, decimals: 1}
claims:
  - {kind: greater, a: "Deterministic flow head, z = 0 (InterNet stand-in), farthest", b: ["Deterministic flow head, z = 0 (InterNet stand-in), closest"], column: Global, factor: 1.2, text: "the farthest plausible annotation is >= 1.2 x farther than the closest on Global (InterNet stand-in)", source: "6.4.3 (Table 6.1): the choice of plausible annotation accounts for 36 mm on Global"}
  - {kind: greater, a: "Deterministic flow head, z = 0 (InterNet stand-in), farthest", b: ["Deterministic flow head, z = 0 (InterNet stand-in), closest"], column: RRR, factor: 1.2, text: "... and on RRR", source: "6.4.3 (Table 6.1): ... and 18 mm on RRR"}
  - {kind: greater, a: "Deterministic MLP head (Fan et al. stand-in), farthest", b: ["Deterministic MLP head (Fan et al. stand-in), closest"], column: Global, factor: 1.2, text: "the farthest annotation is >= 1.2 x farther than the closest on Global (Fan et al. stand-in)", source: "6.4.3 (Table 6.1)"}
  - {kind: greater, a: "Deterministic MLP head (Fan et al. stand-in), farthest", b: ["Deterministic MLP head (Fan et al. stand-in), closest"], column: RRR, factor: 1.2, text: "... and on RRR", source: "6.4.3 (Table 6.1)"}
  - {kind: greater, a: "Deterministic flow head, z = 0 (InterNet stand-in), farthest", b: ["Deterministic flow head, z = 0 (InterNet stand-in), closest"], column: RR*, text: "even root-relative over occluded joints the farthest annotation is farther", source: "6.4.3: even with RR the occluded joints differ by 2 mm on average"}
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
  source: thesis Table 6.1 (experiments/published/table-6.1.csv)
  values:
    InterNet (min): {Global: 67.2, RRR: 24.5, RR*: 22.6}
    InterNet (max): {Global: 103.6, RRR: 42.2, RR*: 24.6}
    Fan et al. (min): {Global: 65.7, RRR: 27.1, RR*: 20.5}
    Fan et al. (max): {Global: 102.1, RRR: 45.9, RR*: 22.5}
