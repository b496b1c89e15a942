table: "6.2"
title: Predicted two-hand pose distributions against MultiHands annotations, MMD²
paper: handflow
description: >-
  100 samples of each method against the accepted MultiHands annotations of each test crop: unbiased MMD² of Eq.
  A.6 with Gaussian kernels sigma = 1..100 mm (1 mm steps, averaged), for Global, RRR and RR joint positions
  (lower is better). A deterministic method is a Dirac distribution (its prediction repeated). The baselines reuse
  HandFlowNet's encoder and flow network (A.10): MC-dropout (p = 0.5 at inference), Gaussian (mu, Sigma), VAE
  (latent 256, KL 4e-4); the two deterministic rows stand in for InterNet and Fan et al. Mean std = the mean
  standard deviation of the sampled joint positions (mm). Global k_xy (not in the thesis) is the cross term of Eq. A.6, the
  kernel-averaged mean k(sample, annotation) without alignment: near 0 when the samples lie beyond the widest
  kernel's reach of every annotation, and then MMD² ranks nothing but the spread of the samples.
rows:
  - name: HandFlowNet
    published_as: HandFlowNet
  - name: VAE
    published_as: VAE
    overrides: {model.head: vae}
  - name: Gaussian
    published_as: Gaussian
    overrides: {model.head: gaussian}
  - name: MC-dropout
    published_as: MCDropout
    overrides: {model.head: mc_dropout}
  - name: Deterministic flow head, z = 0 (InterNet stand-in)
    published_as: InterNet
    overrides: {model.head: deterministic_flow}
  - name: Deterministic MLP head (Fan et al. stand-in)
    published_as: Fan et al.
    overrides: {model.head: deterministic_mlp}
columns:
  - {key: mmd_global, label: Global, unit: "MMD²", better: lower, decimals: 3}
  - {key: mmd_rrr, label: RRR, unit: "MMD²", better: lower, decimals: 3}
  - {key: mmd_rr, label: RR, unit: "MMD²", better: lower, decimals: 3}
  - {key: sample_std_mm, label: Mean std, unit: mm, better: higher, decimals: 1}
  - {key: cross_global, label: "Global k_xy", unit: "", better: higher, decimals: 3}
claims:
  - {kind: best, row: HandFlowNet, column: Global, source: "6.4.5 (Table 6.2): the proposed method best matches the ground-truth distribution, notably on Global"}
  - {kind: best, row: HandFlowNet, column: RRR, source: "6.4.5 (Table 6.2): ... and RRR"}
  - {kind: better, a: HandFlowNet, b: ["Deterministic flow head, z = 0 (InterNet stand-in)", "Deterministic MLP head (Fan et al. stand-in)"], column: Global, text: "the deterministic regressors (Dirac distributions) have a higher Global MMD than HandFlowNet", source: "6.4.5: deterministic methods fail to account for ground-truth variability: one of the worst MMD"}
figures:
  - {kind: bars}
  - {kind: image, row: HandFlowNet, artifact: samples, title: "Fig. 6.5-style: HandFlowNet's samples on the most occluded test crop (seed 0)"}
  - {kind: image, row: Gaussian, artifact: samples, title: "The Gaussian baseline's samples on the same crop (seed 0)"}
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
  source: thesis Table 6.2 (experiments/published/table-6.2.csv)
  values:
    HandFlowNet: {Global: 0.50, RRR: 0.42, RR: 0.44}
    VAE: {Global: 0.61, RRR: 0.47, RR: 0.48}
    Gaussian: {Global: 0.82, RRR: 0.51, RR: 0.46}
    MCDropout: {Global: 0.91, RRR: 0.60, RR: 0.51}
    InterNet: {Global: 1.12, RRR: 0.59, RR: 0.56}
    Fan et al.: {Global: 1.12, RRR: 0.63, RR: 0.50}
