"""The ``hands model`` command: build, info, export, view (its arguments and what each action does).

:func:`add_parser` adds the subcommand to ``hands``'s parser and :func:`run` carries it out. The actions are
plain functions that return what they wrote or a printable string and raise :class:`hands.errors.HandsError`
with one line on bad user input. Pictures are ray-cast by :func:`hands.render.render_buffers`. Heavy modules
(torch, matplotlib, trimesh) are imported by the actions that need them.
"""

from __future__ import annotations

import argparse
import pickle
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hands.errors import HandsError

if TYPE_CHECKING:
    import numpy as np

__all__ = ["EXPORT_FORMATS", "POSE_PRESETS", "add_parser", "build", "export", "info", "run", "view"]

EXPORT_FORMATS = ("mano-pkl", "npz", "obj", "ply")
POSE_PRESETS = ("grasp", "fist", "mean", "rest")
_SKIN = (0.92, 0.74, 0.63)  # RGB of the default skin tone
ACTIONS = ("build", "info", "export", "view")


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``hands model ACTION`` to the subparsers ``sub`` of the ``hands`` parser.

    Args:
        sub: what ``ArgumentParser.add_subparsers`` returned.

    Returns:
        The ``model`` parser.
    """
    p = sub.add_parser("model", help="the hand model: build, info, export, view")
    msub = p.add_subparsers(dest="model_command", metavar="ACTION")
    m = msub.add_parser("build", help="regenerate the built-in hand asset deterministically")
    m.add_argument("--out", type=Path, help="where to write (default: the shipped asset)")
    m = msub.add_parser("info", help="vertex/face counts, proportions, extras, model id")
    m.add_argument("--hand-model", default="builtin", metavar="PATH")
    m.add_argument("--side", default="right", choices=("right", "left"))
    m = msub.add_parser("export", help="write the hand model as mano-pkl, npz, obj or ply")
    m.add_argument("out", type=Path)
    m.add_argument("--format", required=True, choices=EXPORT_FORMATS)
    m.add_argument("--side", default="right", choices=("right", "left"))
    m.add_argument("--hand-model", default="builtin", metavar="PATH")
    m = msub.add_parser("view", help="render a picture of the hand model")
    m.add_argument("--out", type=Path, required=True)
    m.add_argument("--side", default="right", choices=("right", "left"))
    m.add_argument("--hand-model", default="builtin", metavar="PATH")
    return p


def run(args: argparse.Namespace) -> int:
    """Carry out ``hands model ACTION`` as parsed by :func:`add_parser`; prints what it wrote.

    Returns:
        0 (bad input raises :class:`hands.errors.HandsError`).
    """
    action = args.model_command
    if action == "build":
        print(f"wrote {build(args.out)}")
    elif action == "info":
        print(info(args.hand_model, args.side))
    elif action == "export":
        print(f"wrote {export(args.out, args.format, side=args.side, source=args.hand_model)}")
    elif action == "view":
        print(f"wrote {view(args.out, source=args.hand_model, side=args.side)}")
    else:
        raise HandsError(f"hands model: choose an action: {', '.join(ACTIONS)}")
    return 0


def build(out: Path | None = None) -> Path:
    """Regenerate the built-in hand asset.

    Args:
        out: output ``.npz`` (default: the shipped asset ``hands/models/assets/builtin_right.npz``).

    Returns:
        The path written.
    """
    from hands.models.builtin import ASSET_PATH, write_asset

    return write_asset(ASSET_PATH if out is None else Path(out))


def _data(source: str | Path, side: str) -> Any:
    from hands.models.mano_io import load_hand_model_data

    return load_hand_model_data(source, side)


def _lengths_cm(data: Any) -> tuple[float, float]:
    """Palm length (wrist -> middle MCP) and hand length (wrist -> middle fingertip vertex), cm."""
    import numpy as np

    j = data.J_regressor @ data.v_template
    tip = data.v_template[data.fingertip_ids[2]]
    return 100 * float(np.linalg.norm(j[4] - j[0])), 100 * float(np.linalg.norm(tip - j[0]))


def info(source: str | Path = "builtin", side: str = "right") -> str:
    """Human-readable summary of a hand model.

    Args:
        source: ``"builtin"``, a MANO ``.pkl``/``.npz`` file or a folder with ``MANO_RIGHT.pkl``/``MANO_LEFT.pkl``.
        side: ``"right"`` or ``"left"``.

    Returns:
        Multi-line text: id, counts, joints, palm/hand lengths (cm), extras present.
    """
    from hands.models.mano_io import EXTRA_KEYS

    d = _data(source, side)
    palm, hand = _lengths_cm(d)
    extras = [k for k in EXTRA_KEYS if getattr(d, k, None) is not None]
    lines = [
        f"model id:      {d.id}",
        f"source:        {d.source} ({d.side} hand{', mirrored' if d.mirrored else ''})",
        f"vertices:      {d.n_vertices}",
        f"faces:         {d.n_faces}",
        f"joints:        {d.n_joints} (MANO order), betas: {d.n_betas}",
        f"palm length:   {palm:.1f} cm (wrist -> middle MCP)",
        f"hand length:   {hand:.1f} cm (wrist -> middle fingertip)",
        f"pose PCA:      {'yes' if d.hands_components is not None else 'no'}",
        f"extras:        {', '.join(extras) if extras else 'none'}",
    ]
    if d.generator_version:
        lines.append(f"generator:     {d.generator_version}")
    return "\n".join(lines)


def _mano_dict(d: Any) -> dict[str, Any]:
    """Arrays of a model in MANO's pickle layout (plain numpy; dense J_regressor) plus the extras."""
    import numpy as np

    out: dict[str, Any] = {k: np.array(v) for k, v in d.arrays().items()}
    out["J"] = d.J_regressor @ d.v_template
    out["bs_style"] = "lbs"
    out["bs_type"] = "lrotmin"
    if d.generator_version is not None:
        out["generator_version"] = str(d.generator_version)
    out["side"] = d.side
    return out


def _write_obj(path: Path, verts: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"# hands hand model, {len(verts)} vertices, {len(faces)} faces, metres"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def export(out: Path, fmt: str, side: str = "right", source: str | Path = "builtin") -> Path:
    """Write a hand model in another format.

    Args:
        out: output file.
        fmt: ``"mano-pkl"`` (plain-numpy pickle in MANO's key layout, readable by the loader and by code that
            reads MANO pickles), ``"npz"`` (all contract arrays), ``"obj"`` (rest template mesh, metres) or
            ``"ply"`` (rest template mesh with the dense-matching colours as vertex colours).
        side: ``"right"`` or ``"left"`` (the left hand is the mirror x -> -x with flipped face winding).
        source: model to export (``"builtin"`` or a MANO file/folder).

    Returns:
        The path written.

    Raises:
        HandsError: unknown format or unwritable output.
    """
    import numpy as np

    if fmt not in EXPORT_FORMATS:
        raise HandsError(f"--format: expected one of {', '.join(EXPORT_FORMATS)}, got {fmt!r}")
    out = Path(out)
    d = _data(source, side)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if fmt == "mano-pkl":
            with open(out, "wb") as fh:
                pickle.dump(_mano_dict(d), fh, protocol=2)
        elif fmt == "npz":
            arrays = {k: np.array(v) for k, v in d.arrays().items()}
            if d.generator_version is not None:
                arrays["generator_version"] = np.array(d.generator_version)
            with open(out, "wb") as fh:
                np.savez_compressed(fh, side=np.array(d.side), **arrays)
        elif fmt == "obj":
            _write_obj(out, d.v_template, d.f)
        else:
            import trimesh

            colors = None
            if d.dense_colors is not None:
                rgb = np.round(np.asarray(d.dense_colors) * 255).astype(np.uint8)
                colors = np.concatenate([rgb, np.full((d.n_vertices, 1), 255, dtype=np.uint8)], axis=1)
            mesh = trimesh.Trimesh(d.v_template, d.f, vertex_colors=colors, process=False)
            out.write_bytes(mesh.export(file_type="ply"))
    except OSError as exc:
        raise HandsError(f"{out}: cannot write ({exc.strerror or exc})") from None
    return out


# --------------------------------------------------------------------------------------------------------------
# Viewing


def preset_pose(name: str, source: str | Path = "builtin", side: str = "right") -> np.ndarray:
    """A named articulation ``(45,)`` axis-angle (radians).

    ``"rest"``: zeros (flat template); ``"mean"``: ``hands_mean``; ``"grasp"``: mean + 0.9 sd along the first
    pose component (the grasp synergy, oriented towards flexion); ``"fist"``: mean + 1.8 sd along it.
    """
    import numpy as np

    if name not in POSE_PRESETS:
        raise HandsError(f"--pose: expected one of {', '.join(POSE_PRESETS)} or a .npy file, got {name!r}")
    d = _data(source, side)
    if name == "rest" or d.hands_components is None:
        return np.zeros(45)
    if name == "mean":
        return np.array(d.hands_mean)
    from hands.models.builtin.pose import flexion_direction, sample_poses

    comp = np.array(d.hands_components[0])
    flex = flexion_direction()
    if side == "left":
        flex = flex * np.tile([1.0, -1.0, -1.0], 15)  # axis-angle mirror r -> (r_x, -r_y, -r_z)
    comp = comp if float(comp @ flex) >= 0 else -comp
    # spread of the builtin's pose samples along the component (real MANO files: a fixed 0.6 rad)
    sd = float(np.std(sample_poses(4000) @ np.array(_data("builtin", "right").hands_components[0])))
    sd = sd if d.source == "builtin" else 0.6
    return np.array(d.hands_mean) + (0.9 if name == "grasp" else 1.8) * sd * comp


def _pose_from_arg(pose: Any, source: str | Path, side: str) -> tuple[np.ndarray, str]:
    import numpy as np

    if pose is None:
        return preset_pose("grasp", source, side), "grasp"
    if isinstance(pose, str | Path) and str(pose) in POSE_PRESETS:
        return preset_pose(str(pose), source, side), str(pose)
    if isinstance(pose, str | Path):
        p = Path(pose)
        try:
            a = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise HandsError(f"{p}: cannot read pose (.npy with 45 axis-angle values): {exc}") from None
        label = p.name
    else:
        a, label = np.asarray(pose, dtype=np.float64), "pose"
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    if a.shape != (45,):
        raise HandsError(f"{label}: expected 45 axis-angle values (15 joints x 3), got {a.size}")
    return a, label


def _look(view_dir: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import numpy as np

    v = np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    r = np.cross(v, np.asarray(up, float))
    r /= np.linalg.norm(r)
    return v, r, np.cross(r, v)


def render_mesh(
    verts: np.ndarray,
    faces: np.ndarray,
    view_dir: np.ndarray,
    up: np.ndarray,
    size: int = 320,
    vertex_colors: np.ndarray | None = None,
    extent: float | None = None,
) -> np.ndarray:
    """Orthographic picture of a mesh with smooth Lambert + rim shading (ray cast by :mod:`hands.render`).

    The view's camera frame has ``x`` along ``view_dir x up`` (image right), ``y`` along ``-up`` (image down)
    and ``z`` along ``view_dir``; pixel centres sit at integer coordinates and the ``size`` columns span
    ``[-extent, extent]`` around the mesh's bounding-box centre.

    Args:
        verts: (V, 3) vertices, metres.
        faces: (F, 3) faces (CCW outward).
        view_dir: (3,) viewing direction (from the camera into the scene).
        up: (3,) image up direction.
        size: image side, pixels.
        vertex_colors: optional (V, 3) RGB in [0, 1] (default skin tone).
        extent: half side of the viewed square, metres (default: fits the mesh).

    Returns:
        (size, size, 3) float RGB image in [0, 1], white background.
    """
    import numpy as np

    from hands.render import interpolate, render_buffers, vertex_normals

    verts = np.asarray(verts, dtype=np.float64)
    v, r, u = _look(view_dir, up)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    c = 0.5 * (lo + hi)
    ext = 0.55 * float(np.max(hi - lo)) if extent is None else extent
    # camera frame: x = r, y = -u, z = v, the near plane 4 extents in front of the centre
    cam = np.stack([(verts - c) @ r, -(verts - c) @ u, (verts - c) @ v + 4 * ext], axis=1)
    step = 2 * ext / (size - 1)  # metres per pixel; column 0 at x = -ext, column size-1 at x = +ext
    K = np.array([[1 / step, 0.0, (size - 1) / 2], [0.0, 1 / step, (size - 1) / 2], [0.0, 0.0, 1.0]])
    buf = render_buffers([(cam, faces)], K, size, size, orthographic=True)
    mask = buf.mask
    img = np.ones((size, size, 3))
    if mask.any():
        n = interpolate(buf, [vertex_normals(verts, faces)])[mask]
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        light = -v + 0.6 * u + 0.3 * r
        light /= np.linalg.norm(light)
        diffuse = np.clip(n @ light, 0.0, 1.0)
        rim = (1.0 - np.abs(n @ v)) ** 3
        col = np.array([_SKIN]) if vertex_colors is None else interpolate(buf, [np.asarray(vertex_colors)])[mask]
        shade = 0.28 + 0.72 * diffuse
        img[mask] = np.clip(col * shade[:, None] + 0.12 * rim[:, None], 0.0, 1.0)
    return img


def view(out: Path, source: str | Path = "builtin", side: str = "right", pose: Any = None) -> Path:
    """Render a PNG contact sheet of a hand model.

    Top row: the rest template from the back, the palm and the thumb side, and the dense-matching colours.
    Bottom row: the posed hand (``pose``; default the ``"grasp"`` preset) from the back, the palm, the thumb
    side and from the fingertips.

    Args:
        out: output ``.png``.
        source: ``"builtin"`` or a MANO file/folder.
        side: ``"right"`` or ``"left"``.
        pose: None, a preset name (``"grasp"``, ``"fist"``, ``"mean"``, ``"rest"``), a ``.npy`` path or a
            (45,) array of axis-angle articulation (radians).

    Returns:
        The path written.
    """
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from hands.models.hand_model import load_hand_model

    aa, label = _pose_from_arg(pose, source, side)
    model = load_hand_model(source, side, dtype=torch.float64)
    d = model.data
    with torch.no_grad():
        posed = model(pose=torch.as_tensor(aa[None], dtype=torch.float64)).vertices[0].numpy()
    rest = np.asarray(d.v_template)
    faces = np.asarray(d.f)
    m = -1.0 if side == "left" else 1.0
    # canonical frame: fingers -x, back of the hand +y, thumb +z (x mirrored for the left hand)
    fingers_up = np.array([-m, 0.0, 0.0])
    views = {
        "back": (np.array([0.0, -1.0, 0.0]), fingers_up),
        "palm": (np.array([0.0, 1.0, 0.0]), fingers_up),
        "thumb side": (np.array([0.0, 0.0, -1.0]), fingers_up),
        "3/4": (np.array([0.35 * m, -0.6, -0.7]), np.array([-m, 0.0, 0.0])),
    }
    ext = 0.6 * float(np.ptp(rest, axis=0).max())
    fig, axes = plt.subplots(2, 4, figsize=(13, 7))
    panels = [
        (rest, "rest: back", views["back"], None),
        (rest, "rest: palm", views["palm"], None),
        (rest, "rest: thumb side", views["thumb side"], None),
        (rest, "dense matching colours", views["palm"], None if d.dense_colors is None else np.asarray(d.dense_colors)),
        (posed, f"{label}: back", views["back"], None),
        (posed, f"{label}: palm", views["palm"], None),
        (posed, f"{label}: thumb side", views["thumb side"], None),
        (posed, f"{label}: 3/4", views["3/4"], None),
    ]
    for ax, (verts, title, (vd, up), cols) in zip(axes.ravel(), panels, strict=True):
        ax.imshow(render_mesh(verts, faces, vd, up, vertex_colors=cols, extent=ext))
        ax.set_title(title, fontsize=10)
        ax.axis("off")
    palm, hand = _lengths_cm(d)
    fig.suptitle(f"{d.side} hand '{d.source}' (id {d.id}): {d.n_vertices} vertices, {d.n_faces} faces, "
                 f"palm {palm:.1f} cm, hand {hand:.1f} cm", fontsize=11)  # fmt: skip
    fig.tight_layout()
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=80)
    except OSError as exc:
        raise HandsError(f"{out}: cannot write ({exc.strerror or exc})") from None
    finally:
        plt.close(fig)
    return out
