"""The parametric texture model of Section 7.2.3: PCA over the atlas texels (Eqs. 7.1, 7.2).

Each texture ``T_i (S, S, 3)`` is vectorised over the texels of the atlas mask (RGB of every atlas texel),
``C = 1 / (n - 1) sum_i (t_i - t_bar)(t_i - t_bar)^T`` (Eq. 7.1) is diagonalised through the SVD of the centred
data, and a texture is ``t(alpha) = t_bar + Phi alpha`` (Eq. 7.2) with ``k = n - 1`` components by default.

``alpha`` is in texture units (the coefficient on each orthonormal component); the model's prior is
``alpha_j ~ N(0, stddev_j^2)``, ``stddev_j^2`` the eigenvalues of ``C`` (use ``alpha / stddev`` for a
standardised code). ``components`` are stored as full ``(k, S*S*3)`` rows (texel-major, RGB fastest, i.e. the
flattening of ``(S, S, 3)``) that are zero outside the mask, so ``components @ components.T = I``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hands.errors import DataError

__all__ = ["TexturePCA", "build_pca", "load_pca"]

_FORMAT = "hands.html.texture_pca.v1"


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


@dataclass
class TexturePCA:
    """A PCA texture model (module docstring).

    Attributes:
        mean: ``(S, S, 3)`` float32 mean texture ``t_bar`` (zeros outside the mask).
        components: ``(k, S*S*3)`` float32 orthonormal principal directions ``Phi^T`` (rows; zero outside the mask).
        stddev: ``(k,)`` float32 standard deviation of each coefficient (square roots of the eigenvalues).
        mask: ``(S, S)`` bool atlas texels the model covers.
    """

    mean: np.ndarray
    components: np.ndarray
    stddev: np.ndarray
    mask: np.ndarray
    _torch: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        S = self.mask.shape[0] if np.ndim(self.mask) == 2 else -1
        if np.shape(self.mask) != (S, S) or np.shape(self.mean) != (S, S, 3):
            raise ValueError(f"TexturePCA: mask (S, S) and mean (S, S, 3) expected, got {np.shape(self.mask)}, "
                             f"{np.shape(self.mean)}")  # fmt: skip
        k = np.shape(self.stddev)[0] if np.ndim(self.stddev) == 1 else -1
        if np.shape(self.components) != (k, S * S * 3):
            raise ValueError(f"TexturePCA: components ({k}, {S * S * 3}) expected, got {np.shape(self.components)}")
        self.mean = np.asarray(self.mean, dtype=np.float32)
        self.components = np.asarray(self.components, dtype=np.float32)
        self.stddev = np.asarray(self.stddev, dtype=np.float32)
        self.mask = np.asarray(self.mask, dtype=bool)

    @property
    def k(self) -> int:
        """Number of components."""
        return int(self.components.shape[0])

    @property
    def S(self) -> int:
        """Texture size in texels."""
        return int(self.mask.shape[0])

    def _arrays(self, like: Any) -> tuple[Any, Any]:
        """``mean`` and ``components`` as numpy or as torch tensors on ``like``'s device and dtype (cached)."""
        if not _is_torch(like):
            return self.mean, self.components
        import torch

        dtype = like.dtype if like.is_floating_point() else torch.float32
        key = (str(like.device), dtype)
        if key not in self._torch:
            self._torch[key] = (
                torch.as_tensor(self.mean, device=like.device, dtype=dtype),
                torch.as_tensor(self.components, device=like.device, dtype=dtype),
            )
        return self._torch[key]

    def decode(self, alpha: Any) -> Any:
        """Eq. 7.2: ``alpha (..., k)`` -> textures ``(..., S, S, 3)`` (numpy or torch, differentiable in torch).

        Values are not clipped to [0, 1]; texels outside the mask are zero.
        """
        if alpha.shape[-1] != self.k:
            raise ValueError(f"alpha: expected shape (..., {self.k}), got {tuple(alpha.shape)}")
        mean, comp = self._arrays(alpha)
        flat = alpha @ comp if _is_torch(alpha) else np.asarray(alpha, dtype=np.float32) @ comp
        return flat.reshape(*alpha.shape[:-1], self.S, self.S, 3) + mean

    def encode(self, texture: Any, weights: Any = None) -> Any:
        """Least-squares coefficients of textures: ``argmin_alpha sum w (t(alpha) - texture)^2``.

        Args:
            texture: ``(..., S, S, 3)`` textures (numpy or torch).
            weights: ``(..., S, S)`` or ``(..., S, S, 3)`` non-negative texel weights (e.g. a partial texture's
                valid mask), times the model's mask; None: the mask (then ``alpha = Phi^T (t - t_bar)``).

        Returns:
            ``(..., k)`` coefficients (numpy float32 or torch, like ``texture``). Where the weighted system is
            rank deficient the minimum-norm solution is returned (pseudo-inverse).
        """
        S = self.S
        if tuple(texture.shape[-3:]) != (S, S, 3):
            raise ValueError(f"texture: expected shape (..., {S}, {S}, 3), got {tuple(texture.shape)}")
        mean, comp = self._arrays(texture)
        torch_mode = _is_torch(texture)
        if not torch_mode:
            texture = np.asarray(texture, dtype=np.float32)
        lead = tuple(texture.shape[:-3])
        d = (texture - mean).reshape(*lead, S * S * 3)
        if weights is None:
            return d @ comp.T
        if tuple(weights.shape[-2:]) == (S, S):
            weights = weights[..., None]
        if tuple(weights.shape[-3:]) not in ((S, S, 1), (S, S, 3)):
            raise ValueError(
                f"weights: expected shape (..., {S}, {S}) or (..., {S}, {S}, 3), got {tuple(weights.shape)}"
            )
        if torch_mode:
            import torch

            w = torch.as_tensor(weights, dtype=d.dtype, device=d.device).expand(*weights.shape[:-3], S, S, 3)
            w = w.reshape(*w.shape[:-3], S * S * 3)
            a = torch.einsum("...d,kd,jd->...kj", w, comp, comp)
            b = (w * d) @ comp.T
            return (torch.linalg.pinv(a) @ b[..., None])[..., 0]
        w = np.broadcast_to(np.asarray(weights, dtype=np.float32), (*np.shape(weights)[:-3], S, S, 3))
        w = w.reshape(*w.shape[:-3], S * S * 3)
        a = np.einsum("...d,kd,jd->...kj", w, comp, comp, optimize=True)
        b = (w * d) @ comp.T
        return (np.linalg.pinv(a) @ b[..., None])[..., 0].astype(np.float32)

    def sample(self, n: int, rng: np.random.Generator, k: int | None = None) -> np.ndarray:
        """``(n, k)`` coefficients from the prior ``N(0, diag(stddev^2))`` (the first ``k`` components; the rest 0)."""
        k = self.k if k is None else int(k)
        alpha = np.zeros((n, self.k), dtype=np.float32)
        alpha[:, :k] = rng.standard_normal((n, k)) * self.stddev[:k]
        return alpha

    def save(self, path: str | Path) -> Path:
        """Write the model to an ``.npz`` file (atomically); returns the path."""
        from hands.fileio import atomic_write

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path, "wb", fsync=True) as f:
            np.savez_compressed(
                f, format=np.array(_FORMAT), mean=self.mean, components=self.components, stddev=self.stddev,
                mask=self.mask,
            )  # fmt: skip
        return path


def load_pca(path: str | Path) -> TexturePCA:
    """Read a model written by :meth:`TexturePCA.save`.

    Raises:
        DataError: missing, unreadable or malformed file (one line naming the file).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: texture PCA file not found")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except Exception as exc:
        raise DataError(f"{path}: unreadable texture PCA file ({type(exc).__name__})") from None
    if str(arrays.get("format", "")) != _FORMAT:
        raise DataError(f"{path}: not a texture PCA file (format {_FORMAT!r} expected)")
    missing = [k for k in ("mean", "components", "stddev", "mask") if k not in arrays]
    if missing:
        raise DataError(f"{path}: texture PCA file lacks {missing}")
    try:
        return TexturePCA(arrays["mean"], arrays["components"], arrays["stddev"], arrays["mask"])
    except ValueError as exc:
        raise DataError(f"{path}: {exc}") from None


def pca_basis(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA of data rows ``x (n, D)``: mean ``(D,)``, ``k`` orthonormal components ``(k, D)``, stddev ``(k,)``.

    Through the SVD of the centred data (the eigendecomposition of Eq. 7.1 without forming ``C``); signs fixed
    so that each component's largest-magnitude entry is positive.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    mean = x.mean(axis=0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    vt = vt[:k]
    sign = np.sign(vt[np.arange(len(vt)), np.argmax(np.abs(vt), axis=1)])
    vt = vt * np.where(sign == 0, 1.0, sign)[:, None]
    return mean, vt, s[:k] / np.sqrt(max(n - 1, 1))


def build_pca(textures: np.ndarray, mask: np.ndarray, k: int | None = None) -> TexturePCA:
    """Build the texture model of ``n`` textures (Eqs. 7.1, 7.2).

    Args:
        textures: ``(n, S, S, 3)`` float textures in [0, 1] (e.g. :func:`.canonical.canonicalize`).
        mask: ``(S, S)`` bool atlas mask (:func:`.atlas.atlas_mask`); texels outside are ignored.
        k: number of components, ``1 <= k <= n - 1`` (default ``n - 1``, the rank of the centred data).

    Returns:
        the :class:`TexturePCA`.

    Raises:
        ValueError: bad shapes, fewer than 2 textures, or ``k`` out of range.
    """
    textures = np.asarray(textures)
    mask = np.asarray(mask, dtype=bool)
    if textures.ndim != 4 or textures.shape[3] != 3 or textures.shape[1:3] != mask.shape:
        raise ValueError(f"textures: expected shape (n, S, S, 3) matching mask {mask.shape}, got {textures.shape}")
    n, S = textures.shape[0], mask.shape[0]
    if n < 2:
        raise ValueError(f"textures: need at least 2 textures, got {n}")
    k = n - 1 if k is None else int(k)
    if not 1 <= k <= n - 1:
        raise ValueError(f"k: expected 1 <= k <= n - 1 = {n - 1}, got {k}")
    mean, vt, sd = pca_basis(textures[:, mask].reshape(n, -1), k)
    comp = np.zeros((k, S, S, 3), dtype=np.float32)
    comp[:, mask] = vt.reshape(k, -1, 3)
    full_mean = np.zeros((S, S, 3), dtype=np.float32)
    full_mean[mask] = mean.reshape(-1, 3)
    return TexturePCA(full_mean, comp.reshape(k, -1), sd.astype(np.float32), mask)
