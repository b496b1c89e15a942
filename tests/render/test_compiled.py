"""The render layer's compiled loops give the numpy formulations' results to the bit."""

from __future__ import annotations

import numpy as np
import pytest

from hands.render import _compiled
from hands.render.attributes import _vertex_normals_numpy, vertex_normals

pytestmark = pytest.mark.skipif(not _compiled.AVAILABLE, reason="numba not importable: only the numpy path exists")


def test_vertex_normals_equal_the_numpy_ones_bit_for_bit():
    from hands.models.two_hands import TwoHandModel

    model = TwoHandModel()
    rng = np.random.default_rng(0)
    for hand in model.hands:
        faces = hand.faces.numpy()
        v = hand.v_template.double().numpy() + rng.normal(scale=0.002, size=(hand.n_vertices, 3))
        got, want = vertex_normals(v, faces), _vertex_normals_numpy(v, faces.astype(np.int64))
        assert got.dtype == np.float64 and np.array_equal(got, want)
    # an unreferenced vertex and a degenerate face: zero normals, as numpy's
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [2, 0, 0]])
    f = np.array([[0, 1, 2], [0, 1, 4]])
    assert np.array_equal(vertex_normals(v, f), _vertex_normals_numpy(v, f))
    assert np.array_equal(vertex_normals(v, f)[3], np.zeros(3))
    with pytest.raises(IndexError, match="face indices outside"):
        vertex_normals(v, np.array([[0, 1, 9]]))


def _scenes():
    import torch

    from hands.models import load_hand_model

    rng = np.random.default_rng(1)
    k = np.array([[120.0, 0.3, 63.2], [0.0, 131.0, 60.7], [0.0, 0.0, 1.0]])
    for side, shift in (("right", [0.01, 0.0, 0.45]), ("left", [-0.03, 0.01, 0.5])):
        model = load_hand_model("builtin", side=side, dtype=torch.float64)
        pose = torch.as_tensor(rng.normal(0.0, 0.3, (1, 45)))
        v = model(pose=pose, global_orient=torch.tensor([[-np.pi / 2, 0.0, 0.0]], dtype=torch.float64))
        verts = v.vertices[0].numpy()
        yield verts - verts.mean(0) + shift, model.faces.numpy().astype(np.int64), k
    # faces reaching behind the camera and outside the image, a degenerate and an edge-on face
    v = np.array(
        [[0.0, 0.0, 0.5], [0.1, 0.0, 0.5], [0.0, 0.1, -0.2], [0.3, 0.3, 0.6], [0.3, 0.3, 0.6], [0.0, 0.0, 0.7]]
    )
    f = np.array([[0, 1, 2], [3, 4, 0], [0, 1, 5], [1, 3, 5]])
    yield v, f, k


@pytest.mark.parametrize(
    "kwargs", [{}, {"near": 0.47, "far": 0.55}, {"orthographic": True}, {"far": 0.5}, {"near": 0.6}]
)
def test_rasterize_compiled_equals_numpy_bit_for_bit(monkeypatch, kwargs):
    from hands.render import raster

    for verts, faces, k in _scenes():
        k_use = np.array([[300.0, 0.0, 64.0], [0.0, 300.0, 60.0], [0.0, 0.0, 1.0]]) if kwargs.get("orthographic") else k
        fast = raster.rasterize(verts, faces, k_use, 128, 120, **kwargs)
        with monkeypatch.context() as m:
            m.setattr(_compiled, "AVAILABLE", False)
            ref = raster.rasterize(verts, faces, k_use, 128, 120, **kwargs)
        for a, b in zip(fast, ref, strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape
            assert np.array_equal(a, b)
    assert len(fast[0]) > 0 or kwargs.get("near")  # something was drawn
