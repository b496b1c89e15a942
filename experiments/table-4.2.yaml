table: "4.2"
title: k-means F1 of predicted bone lengths for the two test subjects
paper: modelloss
description: >-
  The 20 predicted bone lengths of each NYU-like test frame form a 20-d vector; k-means (k=2) clusters them and the
  F1 score of each cluster against the two test subjects is reported (higher is better). Ground Truth clusters the
  true bone lengths. Rows shared with Tables 4.1 and 4.3 are trained once and reused.
rows:
  - name: Ground Truth
    overrides: {model.method: ground_truth}
  - name: Full+HIM
    overrides: {data.him: true, loss.slack_mm: 25.0}
  - name: Full
  - name: w.o. E_dissim
    overrides: {loss.dissim: 0.0}
  - name: w.o. E_bone
    overrides: {loss.bone: 0.0}
  - name: w.o. E_collision
    overrides: {loss.collision: 0.0}
  - name: w.o. E_lim
    overrides: {loss.lim: 0.0}
  - name: w.o. HANDID
    overrides: {data.handid: false}
columns:
  - {key: f1_s1, label: S1, unit: "", better: higher}
  - {key: f1_s2, label: S2, unit: "", better: higher}
profiles:
  tiny:
    seeds: 1
    overrides:
      data: {n_train: 24, n_handid: 8, n_him: 24, n_test: 16, n_him_test: 8}
      train: {steps: 2, batch_size: 8}
      model: {width: 8}
  smoke:
    seeds: 1
    jobs: 2
    overrides:
      data: {n_train: 600, n_handid: 200, n_him: 600, n_test: 200, n_him_test: 100}
      train: {steps: 120, batch_size: 16, warmup_steps: 10}
      model: {width: 16, input_px: 64}
  full:
    # sized for 2 CPU cores: two rows train at once (jobs), a width-16 encoder on the crop area-resampled to 64 px,
    # 2,000 Adam steps with warm-up + cosine decay (the labelled error has levelled off by then: README, Chapter 4)
    seeds: 3
    jobs: 2
    overrides:
      data: {n_train: 8000, n_handid: 2400, n_him: 8000, n_test: 1000, n_him_test: 500}
      train: {steps: 2000, batch_size: 16}
      model: {width: 16, input_px: 64}
  paper:
    # the thesis's scale, for a GPU (--profile paper --set trainer.accelerator=gpu): ResNet-18 width 64, batch 16,
    # NYU's 72,757 training / 8,252 test frames and HANDID's 3,601; the thesis gives no step count (budget here)
    seeds: 3
    overrides:
      data: {n_train: 72757, n_handid: 3601, n_him: 72757, n_test: 8252, n_him_test: 2000}
      train: {steps: 100000, batch_size: 16}
      model: {width: 64}
published:
  source: thesis Table 4.2 (experiments/published/table-4.2.csv)
  values:
    Ground Truth: {S1: 1.00, S2: 1.00}
    Full+HIM: {S1: 0.70, S2: 0.80}
    Full: {S1: 0.63, S2: 0.70}
    w.o. E_dissim: {S1: 0.57, S2: 0.59}
    w.o. E_bone: {S1: 0.52, S2: 0.42}
    w.o. E_collision: {S1: 0.62, S2: 0.68}
    w.o. E_lim: {S1: 0.60, S2: 0.42}
    w.o. HANDID: {S1: 0.55, S2: 0.54}
claims:
  - {kind: range, row: Ground Truth, column: S1, min: 0.995, text: "Ground Truth F1 is 1.00 for S1 (k-means is meaningful)"}
  - {kind: range, row: Ground Truth, column: S2, min: 0.995, text: "Ground Truth F1 is 1.00 for S2"}
  - {kind: better, a: Full, b: [w.o. E_bone], column: S1}
  - {kind: better, a: Full, b: [w.o. E_bone], column: S2}
  - {kind: better, a: Full, b: [w.o. HANDID], column: S1, source: "4.3.3: without HANDID F1 is close to random"}
  - {kind: better, a: Full+HIM, b: [Full], column: S2, source: "4.3.3: accuracy further improves when HIM is used"}
figures:
  - {kind: bars}
