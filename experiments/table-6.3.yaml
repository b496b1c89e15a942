table: "6.3"
title: HandFlowNet ablation of the training data and the loss terms, MMD²
paper: handflow
description: >-
  MMD² (Eq. A.6, as Table 6.2) of HandFlowNet trained without one loss term or without the MultiHands annotations
  (L_nll and L_DetMag on the single ground truth only). Mean std = mean standard deviation of the sampled joint
  positions (mm; the thesis: 18 mm without L_DetMag, 31 mm with it). Global k_xy (not in the thesis) is the cross term of Eq. A.6, the
  kernel-averaged mean k(sample, annotation) without alignment: near 0 when the samples lie beyond the widest
  kernel's reach of every annotation, and then MMD² ranks nothing but the spread of the samples.
rows:
  - name: HandFlowNet
    published_as: HandFlowNet
  - name: w.o. MultiHands
    published_as: w.o. MultiHands
    overrides: {multihands.train: false}
  - name: w.o. L_DetMag
    published_as: w.o. L_DetMag
    overrides: {loss.detmag: 0}
  - name: w.o. L_J3D
    published_as: w.o. L_J3D
    overrides: {loss.j3d: 0}
  - name: w.o. L_J2D
    published_as: w.o. L_J2D
    overrides: {loss.j2d: 0}
  - name: w.o. L_ψ
    published_as: w.o. L_psi
    overrides: {loss.psi: 0}
  - name: w.o. L_θ
    published_as: w.o. L_theta
    overrides: {loss.theta: 0}
columns:
  - {key: mmd_global, label: Global, unit: "MMD²", better: lower, decimals: 3}
  - {key: mmd_rrr, label: RRR, unit: "MMD²", better: lower, decimals: 3}
  - {key: mmd_rr, label: RR, unit: "MMD²", better: lower, decimals: 3}
  - {key: sample_std_mm, label: Mean std, unit: mm, better: higher, decimals: 1}
  - {key: cross_global, label: "Global k_xy", unit: "", better: higher, decimals: 3}
claims:
  - {kind: better, a: HandFlowNet, b: [w.o. MultiHands], column: Global, source: "6.4.6: multiple annotations in L_nll and L_DetMag further improve the MMD"}
  - {kind: better, a: HandFlowNet, b: [w.o. L_DetMag], column: Global, source: "6.4.6 (Table 6.3): every loss helps"}
  - {kind: better, a: HandFlowNet, b: [w.o. L_J3D], column: Global, source: "6.4.6 (Table 6.3): every loss helps"}
  - {kind: better, a: HandFlowNet, b: [w.o. L_J2D], column: Global, source: "6.4.6 (Table 6.3): every loss helps"}
  - {kind: better, a: HandFlowNet, b: [w.o. L_ψ], column: Global, source: "6.4.6 (Table 6.3): every loss helps"}
  - {kind: better, a: HandFlowNet, b: [w.o. L_θ], column: Global, source: "6.4.6 (Table 6.3): every loss helps"}
  - {kind: greater, a: HandFlowNet, b: [w.o. L_DetMag], column: Mean std, text: "L_DetMag raises the mean standard deviation of the sampled joints", source: "6.4.6: L_DetMag improves the mean std of the joint positions from 18 to 31 mm while lowering the MMD"}
figures:
  - {kind: bars}
  - {kind: image, row: HandFlowNet, artifact: samples, title: "HandFlowNet's samples on the most occluded test crop (seed 0)"}
  - {kind: image, row: w.o. L_DetMag, artifact: samples, title: "w.o. L_DetMag: samples on the same crop (seed 0)"}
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
  source: thesis Table 6.3 (experiments/published/table-6.3.csv); mean std 18 / 31 mm from the text of 6.4.6
  values:
    HandFlowNet: {Global: 0.50, RRR: 0.42, RR: 0.44, Mean std: 31}
    w.o. MultiHands: {Global: 0.53, RRR: 0.44, RR: 0.46}
    w.o. L_DetMag: {Global: 0.72, RRR: 0.49, RR: 0.46, Mean std: 18}
    w.o. L_J3D: {Global: 0.65, RRR: 0.62, RR: 0.52}
    w.o. L_J2D: {Global: 0.74, RRR: 0.74, RR: 0.46}
    w.o. L_psi: {Global: 0.55, RRR: 0.42, RR: 0.45}
    w.o. L_theta: {Global: 0.61, RRR: 0.46, RR: 0.45}
