table: "4.3"
title: Comparison to the state of the art (Match-11) and fit to the observed depth (MDPC on HIM-like data)
paper: modelloss
description: >-
  Match-11 is the mean error (mm) over the 11 keypoints that correspond to joints of the volumetric model, on the
  NYU-like test set. MDPC (minimum distance to the point cloud, mm) is measured on the HIM-like test set, whose 3-D
  labels carry a systematic pose-dependent error (section 4.3.4). The comparison methods are re-implemented on the
  same data with the same encoder and named for what they are; published-only rows show the thesis's number.
  The two "HIM only" rows are the cross-benchmark test of Fig. 4.8 (trained only on HIM-like data).
rows:
  - name: Full+HIM
    overrides: {data.him: true, loss.slack_mm: 25.0}
  - name: Full
  - name: Full+HIM (w.o. E_dissim)
    overrides: {data.him: true, loss.slack_mm: 25.0, loss.dissim: 0.0}
  - name: Kinematic layer, 21 labels (Zhou et al. 2016 style)
    published_as: Zhou et al. 2016
    overrides: {model.method: kinematic, model.supervision: all21, loss.bone: 0.0, loss.lim: 0.0, loss.collision: 0.0}
    note: same encoder and kinematic layer, trained on all 21 keypoint labels with a 3-D keypoint loss only
  - name: Kinematic layer + priors, 21 labels (Malik et al. 2017 style)
    published_as: Malik et al. 2017
    overrides: {model.method: kinematic, model.supervision: all21, loss.collision: 0.0}
    note: as above plus the bone-length and joint-limit priors (Eq. 4.8, 4.9)
  - name: Direct 3-D regression, 21 labels
    overrides: {model.method: direct, model.supervision: all21}
    note: the direct keypoint-regression family of Baek et al. 2018 / Oberweger et al. 2017 / Ge et al. 2017
  - name: Direct 3-D regression +HIM
    published_as: Wu et al. 2018
    overrides: {model.method: direct, model.supervision: all21, data.him: true}
    note: direct regression that also trains on the biased HIM-like labels (the thesis's MDPC comparison is Wu et al. 2018)
  - name: Ground Truth
    published_as: HIM ground truth
    overrides: {model.method: ground_truth}
    note: the labels themselves; on HIM-like data their MDPC measures the label bias
  - name: HIM only
    overrides: {data.train_set: him, data.handid: false, loss.slack_mm: 25.0}
    note: "Fig. 4.8: trained only on HIM-like data, tested on NYU-like data"
  - name: HIM only (w.o. E_dissim)
    overrides: {data.train_set: him, data.handid: false, loss.slack_mm: 25.0, loss.dissim: 0.0}
  - name: Baek et al. 2018
    published_only: true
  - name: Oberweger et al. 2017
    published_only: true
  - name: Ge et al. 2017
    published_only: true
columns:
  - {key: match11_mm, label: Match-11, unit: mm, better: lower}
  - {key: mdpc_median_mm, label: MDPC median (HIM), unit: mm, better: lower}
  - {key: mdpc_mean_mm, label: MDPC mean (HIM), unit: mm, better: lower}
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
  source: thesis Table 4.3; MDPC from section 4.3.4 (notes of experiments/published/table-4.3.csv)
  values:
    Full+HIM: {Match-11: 17.73, MDPC median (HIM): 11.74, MDPC mean (HIM): 13.87}
    Full: {Match-11: 18.50}
    Full+HIM (w.o. E_dissim): {Match-11: 20.01}
    Zhou et al. 2016: {Match-11: 19.21}
    Malik et al. 2017: {Match-11: 18.35}
    Wu et al. 2018: {MDPC median (HIM): 21.97, MDPC mean (HIM): 24.16}
    HIM ground truth: {MDPC median (HIM): 21.54, MDPC mean (HIM): 23.98}
    Baek et al. 2018: {Match-11: 14.71}
    Oberweger et al. 2017: {Match-11: 13.10}
    Ge et al. 2017: {Match-11: 15.09}
claims:
  - kind: less
    a: Full+HIM
    b: Full+HIM (w.o. E_dissim)
    column: Match-11
    source: "4.3.5: the dissimilarity loss is vital to make use of data with erroneous annotations"
  - {kind: better, a: Full, b: ["Kinematic layer, 21 labels (Zhou et al. 2016 style)"], column: Match-11}
  - kind: better
    a: Full+HIM
    b: ["Kinematic layer + priors, 21 labels (Malik et al. 2017 style)", "Kinematic layer, 21 labels (Zhou et al. 2016 style)"]
    column: Match-11
    source: "4.3.4: the proposed method outperforms the kinematic model-based methods of Malik et al. and Zhou et al."
  - kind: better
    a: Full+HIM
    b: [Ground Truth, Direct 3-D regression +HIM]
    column: MDPC median (HIM)
    text: the proposed method's MDPC on HIM-like data is below the biased labels' and the direct-regression baseline's
    source: "4.3.4: proposed 11.74 mm vs HIM ground truth 21.54 mm and Wu et al. 21.97 mm"
  - kind: better
    a: "Direct 3-D regression, 21 labels"
    b: [Full]
    column: Match-11
    source: "4.3.4: methods that directly predict 3D joint positions perform better (on NYU)"
  - kind: better
    a: HIM only
    b: [HIM only (w.o. E_dissim)]
    column: Match-11
    source: "4.3.5 / Fig. 4.8: the dissimilarity loss significantly improves generalization when training only on HIM"
figures:
  - {kind: bars}
  - kind: curves
    curve: pcf_all21
    title: "Fig. 4.5b: percentage of correct frames (All-21)"
    rows: [Full+HIM, Full, Full+HIM (w.o. E_dissim), "Kinematic layer, 21 labels (Zhou et al. 2016 style)", "Kinematic layer + priors, 21 labels (Malik et al. 2017 style)", "Direct 3-D regression, 21 labels"]
    x_label: max joint error threshold (mm)
    y_label: frames (%)
  - kind: curves
    curve: pcf_all21
    title: "Fig. 4.8: cross-benchmark, trained only on HIM-like data, tested on NYU-like data"
    rows: [HIM only, HIM only (w.o. E_dissim)]
    x_label: max joint error threshold (mm)
    y_label: frames (%)
  - {kind: image, row: Full+HIM, artifact: him_frames.png, title: "Fig. 4.6: HIM-like test frames, label (blue) vs prediction (green), with side views"}
