"""Tests of depth pre-processing, augmentation sampling, sensor noise and annotation lifting (thesis Section 4.3.2).

Pixels have integer centres: pixel ``(r, c)`` covers ``[c - 0.5, c + 0.5) x [r - 0.5, r + 0.5)``.
"""

from __future__ import annotations

import numpy as np
import pytest

from hands.data.depth import (
    crop_to_keypoints,
    crop_transform,
    depth_edges,
    keypoints_to_crop,
    kinect_noise,
    lift_annotations,
    normalize_depth,
    preprocess_depth,
    quantize_depth,
    sample_augmentation,
)

K_NYU = np.array([[588.03, 0.0, 320.0], [0.0, 587.07, 240.0], [0.0, 0.0, 1.0]])


def _backproject(u, v, z_mm, K=K_NYU):
    return np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0]) * z_mm / 1000.0


def _hand_image():
    """480 x 640 mm: a tilted 'hand' plate around 620 mm and a far wall at 1500 mm on the right."""
    d = np.zeros((480, 640))
    yy, xx = np.mgrid[0:480, 0:640]
    plate = (np.abs(xx - 330) < 40) & (np.abs(yy - 250) < 55)
    d[plate] = 620.0 + 0.2 * (yy[plate] - 250)
    d[:, 430:] = 1500.0  # inside the crop window, outside the cube
    return d


# ---------------------------------------------------------------------------------------- crop transform


def test_crop_transform_hand_computed():
    K = np.array([[500.0, 0.0, 100.0], [0.0, 400.0, 80.0], [0.0, 0.0, 1.0]])
    t = crop_transform(K, [0.1, -0.05, 0.5], cube_mm=300.0, size=128)
    # centre projects to (100 + 500 * 0.2, 80 - 400 * 0.1) = (200, 40); window 300 x 240 px, whose left / top
    # edge (u = 50, v = -80) is the crop's outer edge -0.5 (integer pixel centres)
    sx, sy = 128 / 300.0, 128 / 240.0
    np.testing.assert_allclose(t.affine, [[sx, 0, -sx * (200 - 150) - 0.5], [0, sy, -sy * (40 - 120) - 0.5]])
    np.testing.assert_allclose(t.affine @ [50.0, -80.0, 1.0], [-0.5, -0.5])
    # the centre lands between the crop's pixels 63 and 64
    np.testing.assert_allclose(keypoints_to_crop(np.array([0.1, -0.05, 0.5]), t), [63.5, 63.5, 0.0])
    # crop focal lengths: f * size / window = size * z / cube
    np.testing.assert_allclose(np.diag(t.K_crop)[:2], [128 * 500 / 300.0, 128 * 500 / 300.0])
    np.testing.assert_allclose(t.inverse_affine @ [63.5, 63.5, 1.0], [200.0, 40.0])


def test_keypoint_round_trip_below_one_pixel():
    rng = np.random.default_rng(0)
    crop = preprocess_depth(_hand_image(), K_NYU, _backproject(330, 250, 620.0))
    pts = _backproject(330, 250, 620.0) + rng.normal(0, 0.05, (21, 3))
    uvz = keypoints_to_crop(pts, crop.transform)
    back = crop_to_keypoints(uvz, crop.transform)
    np.testing.assert_allclose(back, pts, atol=1e-12)
    # and in pixels: reprojecting the recovered points into the original image moves them by < 1e-6 px
    proj = lambda p: (p @ K_NYU.T)[:, :2] / p[:, 2:3]  # noqa: E731
    assert np.abs(proj(back) - proj(pts)).max() < 1e-6
    np.testing.assert_allclose(crop_to_keypoints(keypoints_to_crop(back, crop.transform), crop.transform), pts)


def test_keypoint_lands_on_its_pixel_in_the_crop():
    d = _hand_image()
    d[240:247, 320:327] = 600.0  # a 7 x 7 marked block, larger than a crop pixel's footprint (~2.3 px)
    centre = _backproject(330, 250, 620.0)
    crop = preprocess_depth(d, K_NYU, centre)
    kp = _backproject(323.0, 243.0, 600.0)  # centre of the block (pixel centres 320 .. 326), on its surface
    u, v, z = keypoints_to_crop(kp, crop.transform)
    assert crop.depth[int(np.floor(v + 0.5)), int(np.floor(u + 0.5))] == pytest.approx(z, abs=1e-6)
    assert z == pytest.approx((600.0 - crop.transform.centre_mm) / 150.0)


def test_normalised_range_background_and_out_of_cube():
    d = _hand_image()
    crop = preprocess_depth(d, K_NYU, _backproject(330, 250, 620.0))
    assert crop.depth.shape == (128, 128) and crop.depth.dtype == np.float32
    assert crop.depth.min() >= -1.0 and crop.depth.max() <= 1.0
    hand = crop.depth < 1.0
    assert 0.1 < hand.mean() < 0.9
    # depths within the cube map linearly; the far wall (1500 mm) and no-reading pixels are background 1
    mm = np.where(hand, crop.transform.centre_mm + crop.depth * 150.0, 0.0)
    assert mm[hand].min() >= 620 - 0.2 * 56 - 1e-3 and mm[hand].max() <= 620 + 0.2 * 56 + 1e-3
    np.testing.assert_array_equal(mm[~hand], 0.0)
    assert normalize_depth(np.array([[0.0, np.nan, 470.0, 770.0, 769.0]]), 620.0).tolist() == [
        [1.0, 1.0, -1.0, 1.0, pytest.approx(149 / 150)]
    ]


def test_recentre_moves_along_the_ray_to_the_mean_hand_depth():
    d = np.zeros((480, 640))
    d[200:300, 280:380] = 650.0
    d[200:300, 380:390] = 900.0  # inside the window but outside the first cube: not a hand pixel
    c0 = _backproject(330, 250, 600.0)
    crop = preprocess_depth(d, K_NYU, c0)
    np.testing.assert_allclose(crop.transform.centre_m, c0 * 650.0 / 600.0)
    np.testing.assert_allclose(keypoints_to_crop(crop.transform.centre_m, crop.transform), [63.5, 63.5, 0])
    np.testing.assert_allclose(crop.depth[crop.depth < 1], 0.0, atol=1e-6)  # the plate is at the new centre
    fixed = preprocess_depth(d, K_NYU, c0, recentre=False)
    np.testing.assert_allclose(fixed.transform.centre_m, c0)
    np.testing.assert_allclose(fixed.depth[fixed.depth < 1], 50.0 / 150.0, atol=1e-6)


def test_recentre_without_hand_pixels_keeps_the_centre():
    c0 = _backproject(330, 250, 600.0)
    crop = preprocess_depth(np.zeros((480, 640)), K_NYU, c0)
    np.testing.assert_allclose(crop.transform.centre_m, c0)
    assert (crop.depth == 1.0).all()


def test_crop_near_image_border_fills_background():
    crop = preprocess_depth(np.full((480, 640), 500.0), K_NYU, _backproject(5, 5, 500.0))
    assert (crop.depth[:40, :40] == 1.0).all()  # outside the image
    assert (crop.depth[100:, 100:] == 0.0).all()


def test_preprocess_bad_arguments():
    with pytest.raises(ValueError, match="centre_m"):
        preprocess_depth(np.zeros((10, 10)), K_NYU, [0, 0, -1.0])
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        preprocess_depth(np.zeros((2, 10, 10)), K_NYU, [0, 0, 1.0])
    with pytest.raises(ValueError, match="K must"):
        preprocess_depth(np.zeros((10, 10)), np.eye(2), [0, 0, 1.0])


# ---------------------------------------------------------------------------------------- augmentation


def test_sample_augmentation_is_seeded_and_in_range():
    a, b = sample_augmentation(7), sample_augmentation(7)
    assert a == b
    assert sample_augmentation(8) != a
    for s in range(50):
        aug = sample_augmentation(s, max_rotation_deg=10.0, max_translation_px=2.0, max_depth_offset_mm=5.0)
        assert abs(aug.rotation_rad) <= np.deg2rad(10.0)
        assert max(abs(t) for t in aug.translation_px) <= 2.0 and abs(aug.depth_offset_mm) <= 5.0
    with pytest.raises(ValueError, match="rng"):
        sample_augmentation(None)


# ---------------------------------------------------------------------------------------- sensor noise


def test_quantize_depth_hand_computed():
    # f b = 580 * 75 = 43500; z = 1001 -> disparity 43.4565 px = 347.65 steps -> 348 steps -> 1000 mm
    q = quantize_depth(np.array([[1001.0, 0.0, 2000.0, 2005.0]]))
    np.testing.assert_allclose(q, [[1000.0, 0.0, 2000.0, 43500 / (174 * 0.125)]])
    # the step grows with z^2: ~2.9 mm at 1 m, ~11.5 mm at 2 m
    z = np.linspace(990, 1010, 2001)[None]
    levels_1m = np.unique(np.round(quantize_depth(z), 6))
    z2 = np.linspace(1980, 2020, 2001)[None]
    levels_2m = np.unique(np.round(quantize_depth(z2), 6))
    assert np.diff(levels_1m).mean() == pytest.approx(1000**2 / (8 * 43500), rel=0.02)
    assert np.diff(levels_2m).mean() == pytest.approx(2000**2 / (8 * 43500), rel=0.02)


def test_depth_edges_hand_computed():
    d = np.zeros((5, 6))
    d[1:4, 1:5] = 500.0
    d[1:4, 4] = 560.0  # a 60 mm step between columns 3 and 4
    e = depth_edges(d, jump_mm=30.0)
    expected = np.zeros((5, 6), dtype=bool)
    expected[1:4, 1:5] = True  # every hand pixel touches background or the step, except the inner (2, 2)
    expected[2, 2] = False
    np.testing.assert_array_equal(e, expected)
    assert not depth_edges(np.full((4, 4), 500.0)).any()  # border pixels are not edges


def test_kinect_noise_is_seeded_and_only_touches_what_it_should():
    rng = np.random.default_rng(0)
    d = np.zeros((64, 64))
    d[10:50, 12:40] = 700.0 + rng.uniform(0, 5, (40, 28))
    a, b = kinect_noise(d, 3), kinect_noise(d, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, kinect_noise(d, 4))
    np.testing.assert_array_equal(a[d == 0], 0.0)  # background stays background
    edges = depth_edges(d)
    assert (a[(d > 0) & ~edges] > 0).all()  # only edge pixels go missing
    assert 0.3 < (a[edges] == 0).mean() < 0.7  # about half of them with p = 0.5
    # every surviving value lies on the disparity lattice
    steps = 43500.0 / a[a > 0] / 0.125
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


def test_kinect_noise_switches():
    d = np.zeros((32, 32))
    d[4:28, 4:28] = 800.0
    edges = depth_edges(d)
    only_drop = kinect_noise(d, 0, sigma_mm=0.0, edge_drop_prob=1.0, disparity_step_px=0.0)
    np.testing.assert_array_equal(only_drop, np.where(edges, 0.0, d))
    gauss = kinect_noise(d, 1, sigma_mm=2.0, edge_drop_prob=0.0, disparity_step_px=0.0)
    assert np.std(gauss[d > 0] - 800.0) == pytest.approx(2.0, rel=0.1)
    with pytest.raises(ValueError):
        kinect_noise(d, 0, edge_drop_prob=1.5)


# ---------------------------------------------------------------------------------------- annotations


def test_lift_annotations_visible_occluded_and_missing_depth():
    d = np.zeros((480, 640))
    d[100, 200] = 550.0
    uv = np.array([[200.4, 99.6], [300.0, 50.0], [10.2, 10.7], [-5.0, 3.0]])  # (200.4, 99.6) is pixel (100, 200)
    lifted = lift_annotations(d, uv, visible=[True, False, True, True], K=K_NYU)
    np.testing.assert_array_equal(lifted.is_3d, [True, False, False, False])
    np.testing.assert_allclose(lifted.points_m[0], _backproject(200.4, 99.6, 550.0))
    assert np.isnan(lifted.points_m[1:]).all()
    np.testing.assert_allclose(np.linalg.norm(lifted.rays, axis=1), 1.0)
    ray = _backproject(300.0, 50.0, 1000.0)
    np.testing.assert_allclose(lifted.rays[1], ray / np.linalg.norm(ray))
