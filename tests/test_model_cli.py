"""Tests for the ``hands model`` command (hands.model_cli): build, info, export, view."""

from __future__ import annotations

import pickle

import matplotlib.image as mpimg
import numpy as np
import pytest
import trimesh

from hands import model_cli as commands
from hands.cli import main
from hands.errors import HandsError
from hands.models.builtin import ASSET_PATH
from hands.models.mano_io import hand_model_id, load_hand_model_data

M = np.array([-1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def right():
    return load_hand_model_data("builtin", "right")


def test_info_reports_counts_lengths_and_id(right):
    text = commands.info()
    assert f"vertices:      {right.n_vertices}\n" in text and f"faces:         {right.n_faces}\n" in text
    assert hand_model_id("builtin", "right") in text
    palm = float(text.split("palm length:")[1].split("cm")[0])
    hand = float(text.split("hand length:")[1].split("cm")[0])
    j = right.J_regressor @ right.v_template
    assert palm == pytest.approx(100 * np.linalg.norm(j[4] - j[0]), abs=0.06)
    assert 9.0 <= palm <= 10.0 and 18.0 <= hand <= 19.5
    assert "sphere_centers" in text and "dense_colors" in text
    left = commands.info(side="left")
    assert "left hand, mirrored" in left and hand_model_id("builtin", "left") in left


@pytest.mark.parametrize("fmt", ["obj", "ply"])
def test_mesh_exports_round_trip_and_left_is_mirrored(tmp_path, right, fmt):
    meshes = {}
    for side in ("right", "left"):
        path = commands.export(tmp_path / f"hand_{side}.{fmt}", fmt, side=side)
        m = trimesh.load(path, process=False)
        assert m.vertices.shape == (right.n_vertices, 3) and m.faces.shape == (right.n_faces, 3)
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0  # outward for both sides
        meshes[side] = m
    np.testing.assert_allclose(meshes["right"].vertices, right.v_template, atol=1e-8)
    np.testing.assert_allclose(meshes["left"].vertices, right.v_template * M, atol=1e-8)
    np.testing.assert_array_equal(meshes["left"].faces, right.f[:, [0, 2, 1]])
    assert meshes["left"].volume == pytest.approx(meshes["right"].volume, rel=1e-6)


def test_ply_carries_dense_colours(tmp_path, right):
    m = trimesh.load(commands.export(tmp_path / "h.ply", "ply"), process=False)
    np.testing.assert_allclose(m.visual.vertex_colors[:, :3] / 255.0, right.dense_colors, atol=0.5 / 255 + 1e-9)


@pytest.mark.parametrize("fmt,suffix", [("mano-pkl", "pkl"), ("npz", "npz")])
@pytest.mark.parametrize("side", ["right", "left"])
def test_model_exports_load_back_identically(tmp_path, fmt, suffix, side):
    # a neutral file name: the side must come from the file's own "side" entry
    path = commands.export(tmp_path / f"model.{suffix}", fmt, side=side)
    ref = load_hand_model_data("builtin", side)
    back = load_hand_model_data(path, side)
    assert not back.mirrored and not back.shapedirs_fixed and back.fingertips_from == "file"
    assert back.id == ref.id
    for k, a in ref.arrays().items():
        np.testing.assert_array_equal(getattr(back, k), a, err_msg=k)
    # loading the other side mirrors it back to the builtin's other side
    other = "left" if side == "right" else "right"
    np.testing.assert_allclose(
        load_hand_model_data(path, other).v_template, load_hand_model_data("builtin", other).v_template
    )


def test_mano_pkl_is_a_plain_numpy_dict_in_mano_layout(tmp_path, right):
    path = commands.export(tmp_path / "MANO_RIGHT.pkl", "mano-pkl")
    with open(path, "rb") as fh:
        d = pickle.load(fh, encoding="latin1")
    for k in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f",
              "hands_components", "hands_mean", "J"):  # fmt: skip
        assert isinstance(d[k], np.ndarray), k
    assert d["shapedirs"].shape == (right.n_vertices, 3, 10) and d["posedirs"].shape[2] == 135
    np.testing.assert_allclose(d["J"], right.J_regressor @ right.v_template)
    assert d["bs_style"] == "lbs" and d["side"] == "right"


def test_export_rejects_unknown_format(tmp_path):
    with pytest.raises(HandsError, match="expected one of mano-pkl, npz, obj, ply"):
        commands.export(tmp_path / "x.fbx", "fbx")


@pytest.mark.slow  # a full build (~10 s); tests/models/test_builtin.py already compares a fresh build
def test_build_to_another_path_equals_shipped_asset(tmp_path):
    out = commands.build(tmp_path / "hand.npz")
    with np.load(out) as a, np.load(ASSET_PATH) as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_view_writes_a_hand_picture(tmp_path):
    out = commands.view(tmp_path / "hand.png")
    img = mpimg.imread(out)[..., :3]
    assert img.shape[0] > 300 and img.shape[1] > 600
    skin = (np.abs(img - np.array([0.92, 0.74, 0.63])) < 0.25).all(-1) & (img.sum(-1) < 2.9)
    assert 0.05 < skin.mean() < 0.6  # the hand fills a fair part of the sheet, not all of it


def test_presets_fist_is_more_closed_than_grasp(right):
    from hands.models.builtin import skeleton

    flex = skeleton.to_canonical(skeleton.flexion_axes_atd()[1:]) * 100  # (15, 3) unit flexion axes
    angle = {n: (commands.preset_pose(n).reshape(15, 3) * flex).sum(1).mean() for n in commands.POSE_PRESETS}
    assert angle["rest"] == 0.0 and angle["mean"] < angle["grasp"] < angle["fist"]


def test_view_rejects_bad_pose(tmp_path):
    with pytest.raises(HandsError, match="expected 45"):
        commands.view(tmp_path / "x.png", pose=np.zeros(10))
    with pytest.raises(HandsError, match="expected one of"):
        commands.preset_pose("wave")


def test_model_commands_live_outside_models_and_cast_rays_with_render():
    import importlib.util
    import inspect

    assert importlib.util.find_spec("hands.models.commands") is None  # CLI code left the model layer
    source = inspect.getsource(commands)
    assert "RayMeshIntersector" not in source and "intersects_id" not in source  # no second ray caster


def test_render_mesh_of_a_square_face_on_is_its_exact_silhouette_with_lambert_shading():
    square = np.array([[-0.1, -0.1, 0.0], [-0.1, 0.1, 0.0], [0.1, 0.1, 0.0], [0.1, -0.1, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])  # normal -z: towards a camera looking along +z
    # image up = -y: the OpenCV frame; 32 px over [-0.155, 0.155]: 1 cm a pixel, centres 5 mm from the edges
    img = commands.render_mesh(square, faces, np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0]), size=32,
                               extent=0.155)  # fmt: skip
    hit = (img < 1.0).any(-1)
    cols = np.flatnonzero(np.abs(-0.155 + 0.01 * np.arange(32)) <= 0.1)
    want = np.zeros((32, 32), dtype=bool)
    want[np.ix_(cols, cols)] = True
    np.testing.assert_array_equal(hit, want)
    light = np.array([0.3, -0.6, -1.0]) / np.linalg.norm([0.3, -0.6, -1.0])  # -v + 0.6 u + 0.3 r
    shade = 0.28 + 0.72 * float(np.array([0.0, 0.0, -1.0]) @ light)
    np.testing.assert_allclose(img[hit], np.tile(np.array([0.92, 0.74, 0.63]) * shade, (hit.sum(), 1)), atol=1e-9)


def test_cli_model_info_and_a_missing_action(capsys):
    assert main(["model", "info"]) == 0
    assert "vertices:" in capsys.readouterr().out
    assert main(["model"]) == 2
    assert "choose an action: build, info, export, view" in capsys.readouterr().err
