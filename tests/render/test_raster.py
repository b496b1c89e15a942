"""Tests of the z-buffer rasteriser (hands.render.raster, render_buffers' default backend "raster").

Against the ray casters on two real built-in hands, and on small scenes with hand-computed answers: faces
behind the camera, partly outside the image, degenerate, orthographic, clipped, tied, and empty scenes.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from hands.models import load_hand_model
from hands.models.camera import project
from hands.render import available_backends, camera_rays, first_hit, moller_trumbore, render_buffers
from hands.render.raster import rasterize

REFERENCES = [b for b in ("numpy", "embree") if b in available_backends()]


def _k(f: float, cx: float, cy: float, skew: float = 0.0) -> np.ndarray:
    return np.array([[f, skew, cx], [0.0, f * 1.1, cy], [0.0, 0.0, 1.0]])


def _hand(side: str, shift, pose_seed: int) -> tuple[np.ndarray, np.ndarray]:
    model = load_hand_model("builtin", side=side, dtype=torch.float64)
    pose = torch.as_tensor(np.random.default_rng(pose_seed).normal(0.0, 0.3, (1, 45)))
    orient = torch.tensor([[-np.pi / 2, 0.0, 0.0]], dtype=torch.float64)  # palm towards the camera
    v = model(pose=pose, global_orient=orient).vertices[0].numpy()
    return v - v.mean(0) + np.asarray(shift), model.faces.numpy()


def _triangles(buf, meshes) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of the covered pixels and ``(N, 3, 3)`` corners of the face each one shows."""
    pix = np.flatnonzero(buf.mask)
    ids = zip(buf.mesh_id.flat[pix], buf.face_id.flat[pix], strict=True)
    return pix, np.stack([meshes[m][0][meshes[m][1][f]] for m, f in ids])


def _hit_points(buf, meshes) -> np.ndarray:
    """``(N, 3)`` hit points (barycentric combination of the face corners) of the covered pixels, row-major."""
    pix, tri = _triangles(buf, meshes)
    return np.einsum("pk,pkc->pc", buf.bary.reshape(-1, 3)[pix], tri)


def _pixel_bary(buf, K, meshes, orthographic=False) -> np.ndarray:
    """``(H, W)`` float64: min barycentric of each covered pixel's ray w.r.t. its face (float64), inf elsewhere."""
    origins, dirs = camera_rays(K, buf.width, buf.height, orthographic)
    pix, tri = _triangles(buf, meshes)
    _, bary, _ = moller_trumbore(origins[pix], dirs[pix], tri)
    out = np.full(buf.mask.size, np.inf)
    out[pix] = bary.min(1)
    return out.reshape(buf.mask.shape)


def _assert_agree(new, ref, K, meshes, orthographic=False, min_same=0.995):
    """Same buffers up to pixel centres within rounding of a face's edge (shared edges and silhouettes)."""
    edge = np.minimum(_pixel_bary(new, K, meshes, orthographic), _pixel_bary(ref, K, meshes, orthographic))
    near_edge = edge < 1e-5
    # background mask: differs only where the covering face's edge passes through the pixel centre
    assert not (new.mask != ref.mask)[~near_edge].any()
    both = new.mask & ref.mask
    same = both & (new.face_id == ref.face_id) & (new.mesh_id == ref.mesh_id)
    assert same.sum() >= min_same * both.sum()
    # a different face only where one of the two is hit on its edge, or both at the same depth (coincident)
    other = both & ~same
    assert (near_edge[other] | (np.abs(new.depth - ref.depth)[other] < 1e-9)).all()
    np.testing.assert_allclose(new.depth[same], ref.depth[same], rtol=0, atol=1e-12)
    np.testing.assert_allclose(new.bary[same], ref.bary[same], rtol=0, atol=1e-9)
    assert (new.depth[~new.mask] == 0).all() and (new.bary[~new.mask] == 0).all()
    assert (new.face_id[~new.mask] == -1).all()


@pytest.mark.parametrize("reference", REFERENCES)
@pytest.mark.parametrize(
    ("left_shift", "width", "height"),
    [([-0.05, 0.01, 0.5], 128, 128), ([0.01, 0.0, 0.52], 128, 96)],  # interlocking / left behind right
)
def test_two_hands_agree_with_ray_casting(reference, left_shift, width, height):
    meshes = [_hand("right", [0.05, 0.0, 0.45], 0), _hand("left", left_shift, 1)]
    K = _k(180.0, (width - 1) / 2 + 0.3, (height - 1) / 2 - 0.2, skew=0.7)  # skew + non-square: u/v not swapped
    ref = render_buffers(meshes, K, width, height, backend=reference)
    new = render_buffers(meshes, K, width, height)  # "auto" is the rasteriser
    assert (new.mesh_id == 0).sum() > 800 and (new.mesh_id == 1).sum() > 300
    # the hands overlap: each hides part of the other (compare with each rendered alone)
    alone = [render_buffers([m], K, width, height) for m in meshes]
    assert (alone[1].mask & (new.mesh_id == 0)).sum() > 50
    _assert_agree(new, ref, K, meshes)
    np.testing.assert_allclose(new.bary[new.mask].sum(-1), 1.0, atol=1e-12)
    assert new.bary[new.mask].min() >= -1e-12
    # the hit point of every covered pixel lies on that pixel's ray at the rendered depth
    pix = np.flatnonzero(new.mask)
    points = _hit_points(new, meshes)
    np.testing.assert_allclose(points[:, 2], new.depth.flat[pix], atol=1e-12)
    np.testing.assert_allclose(project(points, K), np.stack([pix % width, pix // width], 1), atol=1e-9)


def test_numpy_backend_identical_at_256():
    meshes = [_hand("right", [0.05, 0.0, 0.45], 2), _hand("left", [-0.05, 0.01, 0.5], 3)]
    K = _k(360.0, 127.5, 127.5)
    _assert_agree(render_buffers(meshes, K, 256, 256), render_buffers(meshes, K, 256, 256, backend="numpy"), K, meshes)


def test_barycentrics_of_a_fronto_parallel_triangle_are_the_2d_ones():
    # at constant depth the perspective-correct barycentrics equal the 2D ones of the pixel centre
    v = np.array([[-0.05, -0.04, 0.5], [0.06, -0.03, 0.5], [0.0, 0.07, 0.5]])
    K = _k(120.0, 15.3, 14.6)
    b = render_buffers([(v, np.array([[0, 1, 2]]))], K, 32, 30)
    uv = project(v, K)
    r, c = 17, 14
    m = np.array([[uv[0, 0], uv[1, 0], uv[2, 0]], [uv[0, 1], uv[1, 1], uv[2, 1]], [1.0, 1.0, 1.0]])
    expected = np.linalg.solve(m, [c, r, 1.0])
    assert b.mask[r, c] and expected.min() > 0.05
    np.testing.assert_allclose(b.bary[r, c], expected, atol=1e-12)
    np.testing.assert_allclose(b.depth[b.mask], 0.5, atol=1e-15)


def test_shared_edge_through_pixel_centres_leaves_no_crack():
    # a square split along its diagonal, which passes exactly through the pixel centres (c, c)
    f, z = 100.0, 0.5
    K = np.array([[f, 0.0, 0.0], [0.0, f, 0.0], [0.0, 0.0, 1.0]])
    corners = np.array([[-0.5, -0.5], [20.5, -0.5], [20.5, 20.5], [-0.5, 20.5]]) * z / f
    v = np.concatenate([corners, np.full((4, 1), z)], axis=1)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    b = render_buffers([(v, faces)], K, 24, 24)
    assert b.mask[:21, :21].all() and not b.mask[21:].any() and not b.mask[:, 21:].any()
    diag = np.arange(21)
    assert (b.face_id[diag, diag] == 0).all()  # exact tie on the shared edge: the lower face index wins
    assert (b.face_id[np.triu_indices(21, 1)] == 0).all() and (b.face_id[np.tril_indices(21, -1)] == 1).all()


def test_tilted_grid_with_vertices_on_pixel_centres_is_watertight():
    # a 12 x 12 vertex grid on the plane z = 0.5 + 0.3 x - 0.2 y whose vertices project exactly onto the pixel
    # centres (3 + 2i, 3 + 2j): every centre on a shared edge or vertex must still be covered (rounding makes
    # about 70 of them fall just outside every face without the 1e-12 edge tolerance)
    K = np.array([[120.0, 0.0, 13.3], [0.0, 126.0, 11.7], [0.0, 0.0, 1.0]])
    cc, rr = np.meshgrid(np.arange(12) * 2 + 3.0, np.arange(12) * 2 + 3.0)
    rays = np.stack([cc.ravel(), rr.ravel(), np.ones(144)], 1) @ np.linalg.inv(K).T
    v = rays * (0.5 / (1.0 - 0.3 * rays[:, 0] + 0.2 * rays[:, 1]))[:, None]
    idx = np.arange(144).reshape(12, 12)
    q = np.stack([idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()], 1)
    mesh = (v, np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]))
    b = render_buffers([mesh], K, 30, 30)
    assert b.mask[3:26, 3:26].all() and b.mask.sum() == 23 * 23
    np.testing.assert_allclose(project(_hit_points(b, [mesh]), K), np.stack(np.nonzero(b.mask)[::-1], 1), atol=1e-9)


@pytest.mark.parametrize("reference", REFERENCES)
def test_faces_behind_the_camera_and_partly_outside_the_image(reference):
    # a floor-like quad from z = -2 (behind the camera: the rays above the horizon meet its plane there, at
    # t < 0) to z = 0.9, much wider than the view, plus a sphere
    quad = np.array([[-1.0, 0.1, -2.0], [1.0, 0.1, -2.0], [1.0, 0.1, 0.9], [-1.0, 0.1, 0.9]])
    quad_f = np.array([[0, 1, 2], [0, 2, 3]])
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    ball = (np.asarray(m.vertices) + [0.02, 0.05, 0.35], np.asarray(m.faces))
    behind = (np.asarray(m.vertices) + [0.0, 0.0, -0.4], np.asarray(m.faces))  # wholly behind: invisible
    meshes = [(quad, quad_f), ball, behind]
    K = _k(40.0, 15.6, 12.3)
    ref = render_buffers(meshes, K, 32, 26, backend=reference)
    new = render_buffers(meshes, K, 32, 26)
    _assert_agree(new, ref, K, meshes)
    # the floor y = 0.1 covers exactly the rows below the horizon (v > cy), up to its far edge z = 0.9
    below = np.arange(26) - 12.3  # v - cy of each row: its rays meet y = 0.1 at z = 0.1 fy / (v - cy)
    floor_rows = (below > 0) & (0.1 * K[1, 1] < 0.9 * below)
    assert (new.mesh_id == 0).any(1).tolist() == floor_rows.tolist()
    assert not (new.mesh_id == 2).any() and (new.mesh_id == 1).sum() > 30
    # independent brute force (every ray against every face) for the visible mesh ids
    origins, dirs = camera_rays(K, 32, 26)
    all_v = np.concatenate([m[0] for m in meshes])
    offsets = np.cumsum([0] + [len(m[0]) for m in meshes])
    all_f = np.concatenate([m[1] + o for m, o in zip(meshes, offsets[:-1], strict=True)])
    hit = first_hit(all_v, all_f, origins, dirs, backend="numpy").reshape(26, 32)
    n_f = np.cumsum([len(m[1]) for m in meshes])
    brute_mesh = np.where(hit >= 0, np.searchsorted(n_f, hit, side="right"), -1)
    assert (brute_mesh == new.mesh_id).mean() > 0.99


def test_degenerate_and_edge_on_triangles_are_never_hit():
    good = np.array([[-0.1, -0.1, 0.5], [0.1, -0.1, 0.5], [0.0, 0.1, 0.5]])
    # in front of the good one: a repeated vertex, three collinear points, and an edge-on triangle whose plane
    # contains the camera centre (x = 0)
    bad = np.array(
        [
            [[-0.1, -0.1, 0.3], [-0.1, -0.1, 0.3], [0.1, 0.1, 0.3]],
            [[-0.1, -0.1, 0.3], [0.0, 0.0, 0.3], [0.1, 0.1, 0.3]],
            [[0.0, -0.1, 0.3], [0.0, 0.1, 0.3], [0.0, 0.0, 0.4]],
        ]
    ).reshape(-1, 3)
    v = np.concatenate([bad, good])
    f = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]])
    K = _k(60.0, 16.0, 16.0)  # cx = 16: the column u = 16 looks along the edge-on triangle's plane
    got = render_buffers([(v, f)], K, 33, 33)
    alone = render_buffers([(good, np.array([[0, 1, 2]]))], K, 33, 33)
    assert alone.mask.sum() > 100
    np.testing.assert_array_equal(got.mask, alone.mask)
    assert (got.face_id[got.mask] == 3).all()
    np.testing.assert_array_equal(got.depth, alone.depth)


def test_triangles_edge_on_to_the_camera_are_never_hit():
    # 40 triangles, each in a plane through the camera centre spanned by two pixel rays: the rays of the pixels
    # on that plane's image line graze it (|det| ~ 1e-18 from rounding, garbage barycentrics), all others
    # meet it only at the camera centre; without the parallel test about half of them show spurious pixels
    K = np.array([[60.0, 0.0, 16.0], [0.0, 66.0, 16.0], [0.0, 0.0, 1.0]])
    _, dirs = camera_rays(K, 33, 33)
    rng = np.random.default_rng(1)
    pairs = rng.integers(0, 33 * 33, (40, 2))
    depth = rng.uniform(0.3, 0.6, (40, 3))
    tri = np.stack([dirs[pairs[:, 0]], dirs[pairs[:, 1]], (dirs[pairs[:, 0]] + dirs[pairs[:, 1]]) * 0.65], 1)
    v = (tri * depth[..., None]).reshape(-1, 3)
    b = render_buffers([(v, np.arange(120).reshape(40, 3))], K, 33, 33)
    assert not b.mask.any()


def test_near_and_far_cut_through_a_face():
    # plane z = 0.5 + 0.3 x: column c sees depth 0.5 / (1 - 0.3 (c - cx) / f), >= 0.5 exactly where c >= cx
    x = np.array([-0.3, 0.3, 0.3, -0.3])
    y = np.array([-0.3, -0.3, 0.3, 0.3])
    v = np.stack([x, y, 0.5 + 0.3 * x], axis=1)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    K = _k(80.0, 20.5, 16.0)
    right = np.broadcast_to(np.arange(40) > 20.5, (32, 40))
    np.testing.assert_array_equal(render_buffers([(v, f)], K, 40, 32, near=0.5).mask, right)
    np.testing.assert_array_equal(render_buffers([(v, f)], K, 40, 32, far=0.5).mask, ~right)
    # orthographic: column c sees x = (c - cx) / fx, the same half (the plane covers the whole image)
    np.testing.assert_array_equal(render_buffers([(v, f)], K, 40, 32, near=0.5, orthographic=True).mask, right)


def test_orthographic_tilted_plane_depth_is_hand_computed():
    # plane z = 0.5 + 0.3 x seen along +z: x = (u - cx) / fx at column u, for every row
    x = np.array([-0.5, 0.5, 0.5, -0.5])
    y = np.array([-0.5, -0.5, 0.5, 0.5])
    v = np.stack([x, y, 0.5 + 0.3 * x], axis=1)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    K = np.array([[50.0, 0.0, 20.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]])
    b = render_buffers([(v, f)], K, 40, 32, orthographic=True)
    assert b.mask.all()
    expected = 0.5 + 0.3 * (np.arange(40) - 20.0) / 50.0
    np.testing.assert_allclose(b.depth, np.broadcast_to(expected, (32, 40)), rtol=0, atol=1e-14)
    # the wrong (perspective) camera gives another depth: the test can tell them apart
    assert not np.allclose(render_buffers([(v, f)], K, 40, 32).depth, b.depth, atol=1e-3)


@pytest.mark.parametrize("reference", REFERENCES)
def test_orthographic_two_hands_agree(reference):
    meshes = [_hand("right", [0.05, 0.0, 0.45], 4), _hand("left", [-0.05, 0.01, 0.5], 5)]
    K = np.array([[400.0, 0.0, 47.5], [0.0, 400.0, 40.0], [0.0, 0.0, 1.0]])
    ref = render_buffers(meshes, K, 96, 80, orthographic=True, backend=reference)
    new = render_buffers(meshes, K, 96, 80, orthographic=True)
    assert (new.mesh_id == 0).sum() > 500 and (new.mesh_id == 1).sum() > 300
    _assert_agree(new, ref, K, meshes, orthographic=True)


@pytest.mark.parametrize("reference", REFERENCES)
def test_near_and_far_clipping_agree(reference):
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.1))
    v, f = np.asarray(box.vertices) + [0.01, 0.0, 0.55], np.asarray(box.faces)  # front z = 0.5, back 0.6
    K = _k(100.0, 16.0, 16.0)
    for near, far in ((0.55, None), (None, 0.55), (0.45, 0.65), (0.0, None)):
        ref = render_buffers([(v, f)], K, 32, 32, near=near, far=far, backend=reference)
        new = render_buffers([(v, f)], K, 32, 32, near=near, far=far)
        _assert_agree(new, ref, K, [(v, f)])
        assert ref.mask.sum() > 200
    # cutting the front away shows the inside of the back face; a far plane before the box hides it all
    np.testing.assert_allclose(render_buffers([(v, f)], K, 32, 32, near=0.55).depth[16, 16], 0.6, atol=1e-12)
    assert not render_buffers([(v, f)], K, 32, 32, far=0.45).mask.any()


def test_chunked_candidates_give_identical_results():
    v, f = _hand("right", [0.0, 0.0, 0.4], 6)
    K = _k(150.0, 31.5, 31.5)
    full = rasterize(v, f.astype(np.int64), K, 64, 64)
    small = rasterize(v, f.astype(np.int64), K, 64, 64, max_pairs=7)
    assert len(full[0]) > 500 and np.all(np.diff(full[0]) > 0)  # ascending unique pixels
    for a, b in zip(full, small, strict=True):
        np.testing.assert_array_equal(a, b)


def test_empty_scenes():
    K = _k(50.0, 8.0, 8.0)
    for meshes in ([], [(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))]):
        b = render_buffers(meshes, K, 16, 12)
        assert not b.mask.any() and b.bary.shape == (12, 16, 3) and (b.face_id == -1).all()
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    for shift in ([0.0, 0.0, -1.0], [-3.0, 0.0, 1.0], [0.0, 0.0, 0.0]):  # behind, outside, around the camera
        b = render_buffers([(v + shift, f)], K, 16, 12)
        assert b.mask.all() if shift == [0.0, 0.0, 0.0] else not b.mask.any()
    # around the camera every pixel sees the inside of the box at |z| = 0.05 (the face in front)
    np.testing.assert_allclose(render_buffers([(v, f)], K, 16, 12).depth, 0.05, atol=1e-12)


def test_first_hit_refuses_the_raster_backend():
    with pytest.raises(ValueError, match="raster is for render_buffers"):
        first_hit(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((1, 3)), np.ones((1, 3)), backend="raster")
