table: "4.1"
title: Model-based loss ablation study (NYU-like synthetic data)
paper: modelloss
description: >-
  Mean per-joint error (mm) on the NYU-like test set (two subjects whose hand shapes the training subject does not
  have). Every row trains the ResNet-18-style encoder with the generative SoG loss and only wrist + fingertip labels
  (Lab-6); each ablation removes one term of Eq. 4.3 or the HANDID-like data. Unlab-15 keypoints are never labelled.
rows:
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
  - {key: unlab15_mm, label: Unlab-15, unit: mm, better: lower}
  - {key: lab6_mm, label: Lab-6, unit: mm, better: lower}
  - {key: all21_mm, label: All-21, unit: mm, better: lower}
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
  source: thesis Table 4.1 (experiments/published/table-4.1.csv)
  values:
    Full: {Unlab-15: 16.13, Lab-6: 20.72, All-21: 17.45}
    w.o. E_dissim: {Unlab-15: 19.06, Lab-6: 21.47, All-21: 19.75}
    w.o. E_bone: {Unlab-15: 18.53, Lab-6: 22.03, All-21: 19.53}
    w.o. E_collision: {Unlab-15: 16.80, Lab-6: 22.20, All-21: 18.34}
    w.o. E_lim: {Unlab-15: 18.72, Lab-6: 22.24, All-21: 19.73}
    w.o. HANDID: {Unlab-15: 17.01, Lab-6: 23.20, All-21: 18.78}
claims:
  - kind: best
    row: Full
    column: All-21
    source: "4.3.3: all components are necessary as removing them from the full method reduces accuracy"
  - kind: best
    row: Full
    column: Unlab-15
    text: every ablation is worse than Full on the unlabelled keypoints (Unlab-15)
    source: "4.3.3: removing E_bone or E_dissim drops the accuracy of keypoints without supervision"
  - kind: better
    a: Full
    b: [w.o. HANDID]
    column: Lab-6
    source: "4.3.3: without HANDID the unseen test hand shapes greatly reduce accuracy on supervised keypoints"
figures:
  - {kind: bars}
  - {kind: curves, curve: pcf_all21, title: "Fig. 4.5a: percentage of correct frames (All-21)", x_label: "max joint error threshold (mm)", y_label: "frames (%)"}
  - {kind: curves, curve: learning_all21, title: "Learning curves: All-21 error of 64 test frames during training (convergence check)", x_label: "training step", y_label: "All-21 error (mm)"}
  - {kind: curves, curve: learning_unlab15, title: "Learning curves: Unlab-15 error of 64 test frames during training", x_label: "training step", y_label: "Unlab-15 error (mm)"}
