"""Tests of the NYU hand dataset loader, fixture writer and keypoint subsets (thesis Section 4.3.2, Fig. 4.4)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import scipy.io

from hands.data.nyu import (
    KEYPOINT_SUBSETS,
    LAB_6,
    MATCH_11,
    MATCH_11_NYU,
    NYU_EVAL_14,
    NYU_JOINT_NAMES,
    NYU_TO_21,
    UNLAB_15,
    camera_to_nyu_xyz,
    load_nyu,
    nyu_intrinsics,
    nyu_to_keypoints21,
    nyu_xyz_to_camera,
    read_nyu_depth,
    write_nyu_fixture,
)
from hands.errors import DataError


def _data(n=3, seed=0):
    rng = np.random.default_rng(seed)
    depth = np.zeros((n, 480, 640))
    depth[:, 200:280, 280:360] = rng.integers(500, 900, (n, 80, 80))
    depth[:, 0, 0] = 65535 // 7  # uses both the high and the low byte
    joints = rng.normal(0.0, 0.04, (n, 36, 3)) + [0.01, 0.02, 0.7]
    return depth, joints


@pytest.fixture
def nyu_root(tmp_path):
    depth, joints = _data()
    write_nyu_fixture(tmp_path, depth, joints, split="test")
    return tmp_path, depth, joints


def _one_line(exc_info, name):
    msg = str(exc_info.value)
    assert "\n" not in msg and name in msg, msg


# ---------------------------------------------------------------------------------------- round trip


def test_fixture_round_trip(nyu_root):
    root, depth, joints = nyu_root
    s = load_nyu(root, split="test")
    assert len(s) == 3 and s.kinect == 1
    np.testing.assert_array_equal(s.frames, [1, 2, 3])
    assert s.joint_names == NYU_JOINT_NAMES
    np.testing.assert_allclose(s.joints, joints, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(s.depths(), depth.astype(np.float32))
    np.testing.assert_array_equal(s.depth(1), depth[1])
    assert s.depth_path(2).name == "depth_1_0000003.png"
    np.testing.assert_allclose(s.K, nyu_intrinsics())
    np.testing.assert_allclose(s.keypoints21, nyu_to_keypoints21(joints))
    # stored uvd is the projection with the NYU intrinsics
    uvw = joints @ nyu_intrinsics().T
    np.testing.assert_allclose(s.joints_uvd[..., :2], uvw[..., :2] / uvw[..., 2:3])
    np.testing.assert_allclose(s.joints_uvd[..., 2], joints[..., 2] * 1000.0)


def test_max_frames_and_kinect_slots(tmp_path):
    depth, joints = _data(4)
    write_nyu_fixture(tmp_path, depth, joints, split="train", kinect=2)
    mat = scipy.io.loadmat(tmp_path / "train" / "joint_data.mat")
    assert mat["joint_xyz"].shape == (2, 4, 36, 3) and mat["joint_uvd"].shape == (2, 4, 36, 3)
    s = load_nyu(tmp_path, split="train", kinect=2, max_frames=2)
    assert len(s) == 2
    np.testing.assert_allclose(s.joints, joints[:2], atol=1e-12)
    np.testing.assert_array_equal(s.depths([1]), depth[1:2])
    with pytest.raises(DataError) as e:
        load_nyu(tmp_path, split="train", kinect=1)  # slot exists, but no depth_1_*.png
    _one_line(e, "depth_1_0000001.png")


def test_file_conventions_y_up_and_mm(tmp_path):
    # a point below the optical axis in the project frame (y down, metres) ...
    joints = np.zeros((1, 36, 3)) + [0.0, 0.0, 0.5]
    joints[0, 0] = [0.05, 0.1, 0.5]
    write_nyu_fixture(tmp_path, np.zeros((1, 480, 640)), joints)
    mat = scipy.io.loadmat(tmp_path / "train" / "joint_data.mat")
    # ... is stored by NYU in mm with y up, and its v lies below the principal point
    np.testing.assert_allclose(mat["joint_xyz"][0, 0, 0], [50.0, -100.0, 500.0])
    np.testing.assert_allclose(mat["joint_uvd"][0, 0, 0], [320 + 588.03 * 0.1, 240 + 587.07 * 0.2, 500.0])
    # NYU's own relation: y_nyu = (cy - v) z / fy
    u, v, z = mat["joint_uvd"][0, 0, 0]
    assert (240.0 - v) * z / 587.07 == pytest.approx(mat["joint_xyz"][0, 0, 0, 1])
    assert str(mat["joint_names"][0, 35][0]) == "PALM_6"
    np.testing.assert_allclose(nyu_xyz_to_camera([[50.0, -100.0, 500.0]]), [[0.05, 0.1, 0.5]])
    np.testing.assert_allclose(camera_to_nyu_xyz([[0.05, 0.1, 0.5]]), [[50.0, -100.0, 500.0]])


def test_depth_png_decoding_green_high_blue_low(tmp_path):
    img = np.zeros((480, 640, 3), dtype=np.uint8)  # OpenCV channel order B, G, R
    img[0, 0] = [0x34, 0x02, 0xFF]  # R ignored: 2 * 256 + 52 = 564 mm
    img[0, 1] = [0x01, 0x7D, 0x00]  # 125 * 256 + 1 = 32001 (no-value code) -> 0
    cv2.imwrite(str(tmp_path / "d.png"), img)
    d = read_nyu_depth(tmp_path / "d.png")
    assert d.dtype == np.float32 and d.shape == (480, 640)
    assert d[0, 0] == 564.0 and d[0, 1] == 0.0 and d[1, 1] == 0.0


# ---------------------------------------------------------------------------------------- keypoint subsets


def test_nyu_to_21_mapping_hand_checked():
    joints = np.arange(36 * 3, dtype=float).reshape(36, 3)
    k21 = nyu_to_keypoints21(joints)
    name = NYU_JOINT_NAMES.index
    np.testing.assert_allclose(k21[0], (joints[name("PALM_1")] + joints[name("PALM_2")]) / 2)  # wrist
    expected = {
        1: "TH_KNU1_B", 2: "TH_KNU2_B", 3: "TH_KNU3_B", 4: "TH_KNU3_A",
        5: "F4_KNU1_B", 6: "F4_KNU2_B", 7: "F4_KNU3_B", 8: "F4_KNU3_A",
        9: "F3_KNU1_B", 12: "F3_KNU3_A", 13: "F2_KNU1_B", 16: "F2_KNU3_A",
        17: "F1_KNU1_B", 18: "F1_KNU2_B", 19: "F1_KNU3_B", 20: "F1_KNU3_A",
    }  # fmt: skip
    for k, n in expected.items():
        np.testing.assert_array_equal(k21[k], joints[name(n)], err_msg=f"keypoint {k}")
    np.testing.assert_allclose(NYU_TO_21.sum(axis=1), 1.0)
    assert nyu_to_keypoints21(np.zeros((2, 5, 36, 3))).shape == (2, 5, 21, 3)
    with pytest.raises(ValueError):
        nyu_to_keypoints21(np.zeros((21, 3)))


def test_keypoint_subsets():
    assert KEYPOINT_SUBSETS["All-21"] == tuple(range(21))
    assert LAB_6 == (0, 4, 8, 12, 16, 20)
    assert sorted(LAB_6 + UNLAB_15) == list(range(21)) and len(UNLAB_15) == 15
    assert MATCH_11 == (2, 3, 4, 6, 8, 10, 12, 14, 16, 18, 20)
    # Match-11 = the 14 evaluated NYU points without the three palm points, and they are All-21 keypoints
    assert set(MATCH_11_NYU) == set(NYU_EVAL_14) - {30, 31, 32}
    joints = np.random.default_rng(0).normal(size=(36, 3))
    np.testing.assert_array_equal(
        np.sort(nyu_to_keypoints21(joints)[list(MATCH_11)], axis=0), np.sort(joints[list(MATCH_11_NYU)], axis=0)
    )


# ---------------------------------------------------------------------------------------- errors


def test_missing_root_and_split(tmp_path):
    with pytest.raises(DataError) as e:
        load_nyu(tmp_path / "nope")
    _one_line(e, "nope")
    with pytest.raises(DataError) as e:
        load_nyu(tmp_path, split="test")
    _one_line(e, "test")
    with pytest.raises(ValueError):
        load_nyu(tmp_path, split="val")


def test_missing_and_corrupt_mat(nyu_root):
    root, *_ = nyu_root
    mat = root / "test" / "joint_data.mat"
    mat.write_bytes(b"MATLAB 5.0 MAT-file, garbage" + bytes(range(256)) * 3)
    with pytest.raises(DataError) as e:
        load_nyu(root, split="test")
    _one_line(e, "joint_data.mat")
    mat.write_bytes(b"")
    with pytest.raises(DataError) as e:
        load_nyu(root, split="test")
    _one_line(e, "joint_data.mat")
    mat.unlink()
    with pytest.raises(DataError) as e:
        load_nyu(root, split="test")
    _one_line(e, "joint_data.mat")


@pytest.mark.parametrize(
    "mutate, key",
    [
        (lambda m: m.pop("joint_xyz"), "joint_xyz"),
        (lambda m: m.pop("joint_names"), "joint_names"),
        (lambda m: m.update(joint_xyz=np.zeros((1, 3, 35, 3))), "joint_xyz"),
        (lambda m: m.update(joint_uvd=np.zeros((3, 36, 3))), "joint_uvd"),
        (lambda m: m.update(joint_uvd=np.zeros((1, 2, 36, 3))), "joint_uvd"),
        (lambda m: m.update(joint_names=m["joint_names"][:, :30]), "joint_names"),
        (lambda m: m["joint_xyz"].__setitem__((0, 1, 2, 0), np.nan), "NaN"),
    ],
)
def test_malformed_mat_contents(nyu_root, mutate, key):
    root, *_ = nyu_root
    path = root / "test" / "joint_data.mat"
    mat = {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}
    mutate(mat)
    scipy.io.savemat(path, mat)
    with pytest.raises(DataError) as e:
        load_nyu(root, split="test")
    _one_line(e, "joint_data.mat")
    assert key in str(e.value)


def test_kinect_out_of_range(nyu_root):
    root, *_ = nyu_root
    with pytest.raises(DataError) as e:
        load_nyu(root, split="test", kinect=3)
    _one_line(e, "joint_data.mat")


def test_missing_corrupt_and_wrong_shape_png(nyu_root):
    root, *_ = nyu_root
    png = root / "test" / "depth_1_0000002.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    s = load_nyu(root, split="test")  # present: the loader only checks existence
    with pytest.raises(DataError) as e:
        s.depth(1)
    _one_line(e, "depth_1_0000002.png")
    cv2.imwrite(str(png), np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(DataError) as e:
        s.depths()
    _one_line(e, "depth_1_0000002.png")
    cv2.imwrite(str(png), np.zeros((480, 640), np.uint16))
    with pytest.raises(DataError) as e:
        s.depth(1)
    _one_line(e, "depth_1_0000002.png")
    png.unlink()
    with pytest.raises(DataError) as e:
        load_nyu(root, split="test")
    _one_line(e, "depth_1_0000002.png")
    with pytest.raises(DataError) as e:
        s.depth(1)
    _one_line(e, "depth_1_0000002.png")


def test_writer_rejects_bad_arrays(tmp_path):
    depth, joints = _data(2)
    with pytest.raises(ValueError):
        write_nyu_fixture(tmp_path, depth[:, :100], joints)
    with pytest.raises(ValueError):
        write_nyu_fixture(tmp_path, depth, joints[:, :21])
    bad = joints.copy()
    bad[0, 0, 2] = -0.1
    with pytest.raises(ValueError):
        write_nyu_fixture(tmp_path, depth, bad)


# ---------------------------------------------------------------------------------------- faults of a --data folder


def _rewrite_mat(path, **arrays):
    mat = {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}
    scipy.io.savemat(path, {**mat, **arrays})


def test_zero_frame_mat_is_one_line(nyu_root):
    root, *_ = nyu_root
    path = root / "test" / "joint_data.mat"
    _rewrite_mat(path, joint_xyz=np.zeros((1, 0, 36, 3)), joint_uvd=np.zeros((1, 0, 36, 3)))
    with pytest.raises(DataError, match="no frames") as e:
        load_nyu(root, split="test")
    _one_line(e, "joint_data.mat")


@pytest.mark.parametrize("frame", [0, 2])
def test_all_zero_joints_are_one_line(nyu_root, frame):
    root, _, joints = nyu_root
    path = root / "test" / "joint_data.mat"
    xyz = scipy.io.loadmat(path)["joint_xyz"].copy()
    xyz[0, frame] = 0.0
    _rewrite_mat(path, joint_xyz=xyz)
    with pytest.raises(DataError, match=f"depth <= 0.*frame {frame + 1}") as e:
        load_nyu(root, split="test")
    _one_line(e, "joint_data.mat")


@pytest.mark.parametrize("where", ["png", "mat", "split", "root"])
def test_symlink_loops_are_one_line(nyu_root, where):
    root, *_ = nyu_root
    target = {
        "png": root / "test" / "depth_1_0000002.png",
        "mat": root / "test" / "joint_data.mat",
        "split": root / "test",
        "root": root / "loop",
    }[where]
    if target.is_dir():
        import shutil

        shutil.rmtree(target)
    else:
        target.unlink(missing_ok=True)
    target.symlink_to(target.name)  # a link to itself
    with pytest.raises(DataError, match="symlink loop") as e:
        load_nyu(target if where == "root" else root, split="test")
    _one_line(e, target.name)
