"""Encoder and model-based decoder of the chapter-4 paper (thesis Section 4.2, 4.2.3 and 4.3.1).

**Encoder.** A ResNet-18-style CNN (He et al., 2016: BasicBlocks ``[2, 2, 2, 2]``) written here, on a
``1 x 128 x 128`` normalised depth crop. The thesis fine-tunes an ImageNet-pretrained ResNet-18; no pretrained
weights are available offline, so the encoder is trained from scratch. ``width`` is the number of channels of the
stem and the first stage (64 = ResNet-18; the stages have ``width x (1, 2, 4, 8)`` channels). Spatial sizes for a
128 px input: stem 64, max-pool 32, stages 32 / 16 / 8 / 4, global average pool, one linear head.

**Heads** (``method``):

* ``"proposed"`` / ``"kinematic"``: 46 numbers = 3 rotation + 3 translation + 20 articulation angles (the 26 pose
  parameters ``theta`` of Section 4.2.1) + 20 bone-PCA coefficients ``alpha`` (the thesis' ``beta`` of Eq. 4.1).
* ``"direct"``: 63 numbers = 21 x 3 keypoints.

**Output scaling and initialisation** (so that an untrained network predicts a plausible hand):

* rotation, relative to the **default orientation** ``R0`` (:func:`default_rotation`: fingers pointing up in the
  image (camera ``-y``), palm facing the camera (palmar normal = camera ``-z``), radial side (thumb) towards camera
  ``+x``), in one of two parameterisations (``model.rotation``):

  - ``"euler"`` (the thesis): ``R = euler_to_matrix(e, "XYZ") @ R0`` with ``e`` 3 Euler angles in radians, bias 0.
    A pure in-plane rotation (about the camera axis, the augmentation of Section 4.3.2) is the last angle alone;
    the gimbal lock of the XYZ convention is at ``e_y = +-90 deg``. (The skeleton's own Euler angles of ``R0``
    are ``(116, 87, -26) deg`` for the builtin hand, next to its gimbal lock, hence the relative form.)
  - ``"6d"`` (default; DESIGN.md: "6D for networks"): ``R = gram_schmidt(r + r_I) @ R0`` with ``r`` 6 numbers
    and ``r_I`` the 6D code of the identity (Zhou et al., 2019), no singularity. On the synthetic NYU-like data
    (palm or back towards the camera, +-40 deg) it learned faster: 44.5 vs 50.3 mm All-21 after 600 steps
    (width 16, 200 + 60 frames, one seed).
* translation: wrist position ``= centre + 0.1 m x t``, i.e. ``t`` is an offset from the crop cube centre in units
  of 0.1 m; its bias is set so that at ``t = t0`` the mean rest keypoint lies at the crop centre.
* articulation: radians, bias 0 (the flat rest pose, inside the joint limits).
* ``alpha``: standard-normal units of the bone-length PCA (Eq. 4.1), bias 0 (the mean bone lengths).
* direct: keypoints ``= centre + 0.1 m x k``, bias = the rest keypoints in ``R0``, centred on the crop centre.

The last linear layer's weights are initialised with a small standard deviation (1e-3 of PyTorch's default), so
the initial prediction is the bias for every image; Adam then moves them at its usual rate.

**Decoder** (:func:`decode_hand`, Section 4.2.3): forward kinematics of the :class:`~hands.models.skeleton.Skeleton`
in the hand's own frame (zero global pose), then the global rigid transform, and the Sum-of-Gaussians volume
(:class:`~hands.models.sog.SoGHand`) on the posed bones. The result is identical to ``skeleton(theta, b)`` with the
26-vector ``theta`` whose first 3 entries are the skeleton's Euler angles of ``R`` (returned as ``theta``).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from hands.models.rotations import euler_to_matrix, matrix_to_euler, rotation_6d_to_matrix
from hands.models.skeleton import EULER_CONVENTION, N_BONES, N_DOF, Skeleton, skeleton_axes
from hands.models.sog import SoGHand

__all__ = [
    "METHODS",
    "BasicBlock",
    "ModelLossNet",
    "ResNetEncoder",
    "decode_hand",
    "default_rotation",
]

METHODS = ("proposed", "kinematic", "direct")
ROTATIONS = ("euler", "6d")
TRANSLATION_UNIT_M = 0.1  # translation / direct keypoint outputs are in units of 0.1 m
_N_ART = N_DOF - 6
_HEAD_INIT_SCALE = 1e-3

# Camera-frame targets of the skeleton's palm frame (columns along, radial, palmar normal) in the default
# orientation: fingers up (-y), radial side towards +x, palm facing the camera (-z).
_R0_TARGET = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def default_rotation(skeleton: Skeleton) -> Tensor:
    """Default orientation ``R0`` of the hand relative to the camera (the initial network prediction).

    ``R0`` maps the skeleton's rest palm frame (wrist -> middle MCP, radial direction, palmar normal; see
    :func:`hands.models.skeleton.skeleton_axes`) to camera ``-y`` (fingers up in the image), ``+x`` (thumb side
    right) and ``-z`` (palm facing the camera). Derived from the rest keypoints, so it holds for any MANO-format
    model. For the builtin hand (fingers along model ``-x``, palm normal model ``-y``) it is close to a rotation
    of 90 deg about model ``z`` followed by 180 deg about camera ``y``.

    Args:
        skeleton: the chapter-4 skeleton.

    Returns:
        ``(3, 3)`` rotation in the skeleton's dtype: ``x_camera = R0 @ x_model``.
    """
    kp = skeleton.rest_keypoints.detach().double().cpu().numpy()
    frame = skeleton_axes(kp, skeleton.side)["palm_frame"]
    m = _R0_TARGET @ frame.T
    u, _, vt = np.linalg.svd(m)  # nearest rotation (the palm frame is orthonormal up to ~1e-3)
    r0 = u @ vt
    if np.linalg.det(r0) < 0:
        raise ValueError("default_rotation: the rest palm frame has an unexpected handedness")
    return torch.as_tensor(r0, dtype=skeleton.rest_keypoints.dtype)


# ---------------------------------------------------------------------------------------------- encoder
class BasicBlock(nn.Module):
    """ResNet BasicBlock: two 3x3 conv + BN, identity (or 1x1 conv + BN) shortcut, ReLU after the sum."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: Tensor) -> Tensor:
        """``(B, c_in, H, W) -> (B, c_out, H / stride, W / stride)``."""
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + self.shortcut(x))


class ResNetEncoder(nn.Module):
    """ResNet-18-style encoder (BasicBlocks ``[2, 2, 2, 2]``) on ``(B, in_channels, H, W)`` images.

    Args:
        width: channels of the stem and first stage (64 = ResNet-18).
        in_channels: input channels (1 for a depth crop).
        blocks: BasicBlocks per stage.

    Attributes:
        out_features: ``8 * width``, the length of the pooled feature vector.
    """

    def __init__(self, width: int = 64, in_channels: int = 1, blocks: tuple[int, ...] = (2, 2, 2, 2)) -> None:
        super().__init__()
        if width < 1:
            raise ValueError(f"width must be >= 1, got {width}")
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, width, 7, 2, 3, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        )
        layers: list[nn.Module] = []
        c = width
        for i, n in enumerate(blocks):
            c_out = width * 2**i
            for j in range(n):
                layers.append(BasicBlock(c, c_out, stride=2 if (j == 0 and i > 0) else 1))
                c = c_out
        self.layers = nn.Sequential(*layers)
        self.out_features = c
        for mod in self.modules():
            if isinstance(mod, nn.Conv2d):
                nn.init.kaiming_normal_(mod.weight, mode="fan_out", nonlinearity="relu")
        # zero-init the last BN of each residual branch (Goyal et al., 2017): each block starts as the identity
        for mod in self.modules():
            if isinstance(mod, BasicBlock):
                nn.init.zeros_(mod.bn2.weight)

    def forward(self, x: Tensor) -> Tensor:
        """``(B, C, H, W) -> (B, 8 * width)`` globally average-pooled features."""
        return self.layers(self.stem(x)).mean(dim=(2, 3))


# ---------------------------------------------------------------------------------------------- network
class ModelLossNet(nn.Module):
    """Encoder + linear head of the chapter-4 methods, with documented output scaling (see the module docstring).

    Args:
        skeleton: the chapter-4 skeleton (for the initial biases; not stored).
        method: ``"proposed"`` / ``"kinematic"`` (pose + bone-PCA code) or ``"direct"`` (21 x 3 keypoints).
        width: encoder base channels.
        rotation: ``"6d"`` or ``"euler"`` (thesis); only for the kinematic methods.
        input_px: side of the image the encoder sees: the ``(B, 1, H, W)`` crop is area-resampled to
            ``input_px x input_px`` first when its side differs (128 = the thesis's crop, no resampling; 64 makes
            the encoder ~3x cheaper on a CPU, for the ``full`` profile). The loss still sees the full crop.
    """

    def __init__(
        self, skeleton: Skeleton, method: str = "proposed", width: int = 64, rotation: str = "6d", input_px: int = 128
    ) -> None:
        super().__init__()
        if input_px < 16:
            raise ValueError(f"input_px must be >= 16, got {input_px}")
        self.input_px = int(input_px)
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if rotation not in ROTATIONS:
            raise ValueError(f"rotation must be one of {ROTATIONS}, got {rotation!r}")
        self.method = method
        self.rotation = rotation
        self.n_alpha = int(skeleton.bone_pca.n_components)
        self.encoder = ResNetEncoder(width)
        r0 = default_rotation(skeleton).float()
        self.register_buffer("r0", r0)
        rest = skeleton.rest_keypoints.detach().float()
        n_rot = 3 if rotation == "euler" else 6
        self.n_rot = n_rot
        if method == "direct":
            n_out = 63
            bias = ((rest - rest.mean(0)) @ r0.T / TRANSLATION_UNIT_M).reshape(-1)
        else:
            n_out = n_rot + 3 + _N_ART + self.n_alpha
            bias = torch.zeros(n_out)
            # wrist such that the mean rest keypoint is at the crop centre: wrist = -R0 (mean - wrist_rest)
            bias[n_rot : n_rot + 3] = -(r0 @ (rest.mean(0) - rest[0])) / TRANSLATION_UNIT_M
            lo, hi = skeleton.lower[6:].float(), skeleton.upper[6:].float()
            bias[n_rot + 3 : n_rot + 3 + _N_ART] = torch.zeros(_N_ART).clamp(lo, hi)
        self.head = nn.Linear(self.encoder.out_features, n_out)
        with torch.no_grad():
            self.head.weight.mul_(_HEAD_INIT_SCALE)
            self.head.bias.copy_(bias)

    def forward(self, depth: Tensor, centre: Tensor) -> dict[str, Tensor]:
        """Encode depth crops into hand parameters.

        Args:
            depth: ``(B, 1, H, W)`` normalised depth in ``[-1, 1]`` (128 x 128 in the thesis).
            centre: ``(B, 3)`` crop cube centre, camera frame, metres.

        Returns:
            kinematic methods: ``rotation (B, 3, 3)`` (camera from hand), ``wrist (B, 3)`` metres,
            ``articulation (B, 20)`` radians, ``alpha (B, K)``; direct: ``keypoints (B, 21, 3)`` metres, camera
            frame.
        """
        if depth.dim() != 4 or depth.shape[1] != 1:
            raise ValueError(f"depth must be (B, 1, H, W), got {tuple(depth.shape)}")
        if centre.shape != (depth.shape[0], 3):
            raise ValueError(f"centre must be ({depth.shape[0]}, 3), got {tuple(centre.shape)}")
        if depth.shape[-2:] != (self.input_px, self.input_px):
            depth = nn.functional.interpolate(depth, size=(self.input_px, self.input_px), mode="area")
        out = self.head(self.encoder(depth))
        if self.method == "direct":
            return {"keypoints": centre[:, None] + TRANSLATION_UNIT_M * out.reshape(-1, 21, 3)}
        k = self.n_rot
        r0 = self.r0.to(out.dtype)
        if self.rotation == "euler":
            rot = euler_to_matrix(out[:, :k], EULER_CONVENTION) @ r0
        else:
            eye6 = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=out.dtype, device=out.device)
            rot = rotation_6d_to_matrix(out[:, :k] + eye6) @ r0
        return {
            "rotation": rot,
            "wrist": centre + TRANSLATION_UNIT_M * out[:, k : k + 3],
            "articulation": out[:, k + 3 : k + 3 + _N_ART],
            "alpha": out[:, k + 3 + _N_ART :],
        }


# ---------------------------------------------------------------------------------------------- decoder
def decode_hand(
    skeleton: Skeleton,
    sog: SoGHand,
    rotation: Tensor,
    wrist: Tensor,
    articulation: Tensor,
    alpha: Tensor,
) -> dict[str, Tensor]:
    """Model-based decoder (Section 4.2.3): skeleton, bone lengths and SoG volume from the hand code.

    Args:
        skeleton: the chapter-4 skeleton.
        sog: the SoG hand attached to it.
        rotation: ``(B, 3, 3)`` global rotation (camera from hand model frame).
        wrist: ``(B, 3)`` wrist position, camera frame, metres.
        articulation: ``(B, 20)`` articulation angles, radians (``theta[:, 6:]``).
        alpha: ``(B, K)`` bone-length PCA coefficients (Eq. 4.1).

    Returns:
        dict with ``keypoints (B, 21, 3)`` m, ``bone_lengths (B, 20)`` m, ``mu (B, G, 3)`` m, ``sigma (B, G)`` m
        (all camera frame) and ``theta (B, 26)`` (skeleton Euler XYZ angles of ``rotation``, wrist, articulation).
    """
    b = articulation.shape[0]
    if rotation.shape != (b, 3, 3) or wrist.shape != (b, 3) or articulation.shape != (b, _N_ART):
        raise ValueError(
            f"decode_hand expects rotation (B, 3, 3), wrist (B, 3), articulation (B, 20), got "
            f"{tuple(rotation.shape)}, {tuple(wrist.shape)}, {tuple(articulation.shape)}"
        )
    bone_lengths = skeleton.bone_pca.lengths(alpha)  # Eq. 4.1
    if bone_lengths.shape != (b, N_BONES):
        raise ValueError(f"decode_hand: alpha {tuple(alpha.shape)} does not match the batch {b}")
    theta_local = torch.cat([articulation.new_zeros(b, 6), articulation], dim=1)
    skel = skeleton(theta_local, bone_lengths)  # hand frame, wrist at the origin
    mu_local, sigma = sog.pose_from_skeleton(skel, bone_lengths)
    rt = rotation.transpose(1, 2)
    keypoints = skel.keypoints @ rt + wrist[:, None]
    mu = mu_local @ rt + wrist[:, None]
    euler = matrix_to_euler(rotation.detach(), EULER_CONVENTION)  # reporting only (no gradient)
    theta = torch.cat([euler, wrist, articulation], dim=1)
    return {"keypoints": keypoints, "bone_lengths": bone_lengths, "mu": mu, "sigma": sigma, "theta": theta}
