"""Synthetic hand "scans" for the texture model (a stand-in for the 51 captured subjects of Section 7.2.1).

Each subject has two hands (left then right; the left is mirrored into the right hand's UV space, so its
texture is used as is). Each hand has a ground-truth albedo in the UV atlas (:mod:`.atlas`) and is captured
twice, palm up (the palm-side texels) and palm down (the back-side texels), as partial textures with:

* **Albedo**: a skin tone drawn from Goldman-like tone groups (I lightest .. VI darkest, on the skin ramp of
  :data:`hands.papers.rgb2hands.synthetic.SKIN_RAMP`, shared by the subject's two hands), the palm lighter and
  pinker than the back (blended by the per-texel palm weight), nails, knuckle creases and palm lines, bluish
  veins on the back of the hand, freckles on the back for some (lighter-skinned) subjects, texel noise.
* **Baked shading** (smooth, Lambertian, no cast shadows): ``I tint (a + (1 - a) max(0, n . l)) (1 - g (1 -
  h)^2)`` with ``n`` the rest-pose normal, ``l`` a random light direction within ``light_spread_deg`` of the
  camera above the hand, ``I`` a random intensity, ``a`` the ambient level, and a darkening ``g`` toward the
  resting surface (``h`` in [0, 1] is the height above the surface the hand rests on).
* **Capture defects**: a sub-texel UV shift per capture (misalignment, bilinear resampling), Gaussian noise,
  and ``unset_fraction`` of the captured texels unset (speckle + small holes, Section 7.2.2: ~6.5 %).

A capture covers its side of the atlas plus an overlap band (``|palm_weight - 0.5| < overlap``) that the
stitching of :mod:`.canonical` blends across. Texels of the other side are unset. Everything is a
deterministic function of the parameters and the seed (subject ``i`` draws from ``default_rng([seed, i])``,
so the first subjects do not change with ``n_subjects``), cached by fingerprint (:func:`hands.data.cache.cached`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hands.papers.html.atlas import AtlasMaps, atlas_maps, push_pull

__all__ = ["GOLDMAN_GROUPS", "SCANS_DEFAULTS", "SCANS_VERSION", "Scans", "make_scans", "scan_params"]

SCANS_VERSION = "1"

# Parameters of the generator (``make_scans`` reads these keys of its config; ranges are uniform draws).
SCANS_DEFAULTS: dict[str, Any] = {
    "n_subjects": 51,  # captured subjects (Section 7.2.1); 2 hands each
    "texture_px": 64,  # S (tiny 32, smoke 64, full 128)
    "unset_fraction": 0.065,  # unset texels of a capture's own side (Section 7.2.2)
    "misalign_px": 0.5,  # largest UV shift of a capture, texels (per axis)
    "overlap": 0.15,  # captures see palm_weight >= 0.5 - overlap (palm) / <= 0.5 + overlap (back)
    "intensity": (0.8, 1.15),  # light intensity I
    "ambient": (0.35, 0.55),  # ambient level a
    "light_spread_deg": 45.0,  # largest angle between the light and the direction up from the surface
    "surface_shadow": (0.2, 0.45),  # darkening g toward the resting surface
    "light_tint": 0.03,  # std of the light's per-channel tint
    "noise": 0.01,  # std of the capture noise
    "freckle_prob": 0.35,  # probability of freckles for the lightest tone groups (scaled down for darker)
}

# Goldman-like tone groups: (centre on SKIN_RAMP 0 darkest .. 1 lightest, half width, share of the subjects).
GOLDMAN_GROUPS = np.array(
    [
        [0.93, 0.05, 0.20],  # I
        [0.80, 0.06, 0.25],  # II
        [0.66, 0.06, 0.20],  # III
        [0.50, 0.07, 0.15],  # IV
        [0.32, 0.07, 0.10],  # V
        [0.12, 0.08, 0.10],  # VI
    ]
)


@dataclass(frozen=True)
class Scans:
    """Synthetic scans of ``N`` subjects (module docstring); arrays read-only, float32 colours in [0, 1].

    Attributes:
        albedo: ``(N, 2, S, S, 3)`` ground-truth albedo per subject and hand (0 left, 1 right), zeros outside
            the atlas (evaluation only).
        captures: ``(N, 2, 2, S, S, 3)`` partial shaded textures per subject, hand and capture (0 palm up, i.e.
            the palm side; 1 palm down, the back side); zeros where unset.
        valid: ``(N, 2, 2, S, S)`` bool, the set texels of each capture.
        intensity: ``(N, 2, 2)`` float32, the light intensity ``I`` of each capture.
        tone: ``(N,)`` float32 skin tone on the ramp (0 darkest, 1 lightest).
        group: ``(N,)`` int64 Goldman-like tone group (0 = I .. 5 = VI).
        fingerprint: the cache key of the parameters and seed.
    """

    albedo: np.ndarray
    captures: np.ndarray
    valid: np.ndarray
    intensity: np.ndarray
    tone: np.ndarray
    group: np.ndarray
    fingerprint: str = ""

    @property
    def n_subjects(self) -> int:
        """Number of subjects ``N``."""
        return int(self.albedo.shape[0])

    @property
    def S(self) -> int:
        """Texture size in texels."""
        return int(self.albedo.shape[2])

    @property
    def nbytes(self) -> int:
        """Total size of the arrays, bytes."""
        return sum(int(getattr(self, k).nbytes) for k in _ARRAYS)

    def textures_albedo(self) -> np.ndarray:
        """``(2N, S, S, 3)`` ground-truth albedo in texture order (texture ``2 i + h``: subject ``i``, hand ``h``)."""
        return self.albedo.reshape(-1, self.S, self.S, 3)


_ARRAYS = ("albedo", "captures", "valid", "intensity", "tone", "group")


def scan_params(config: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The generator's parameters: :data:`SCANS_DEFAULTS` overridden by the same keys of ``config``.

    Raises:
        ValueError: a value out of range (one line naming the key).
    """
    p = dict(SCANS_DEFAULTS)
    for k in SCANS_DEFAULTS:
        if config is not None and k in config:
            p[k] = config[k]
    for k in ("n_subjects", "texture_px"):
        v = p[k]
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < (1 if k == "n_subjects" else 8):
            raise ValueError(f"{k}: expected an integer >= {1 if k == 'n_subjects' else 8}, got {v!r}")
        p[k] = int(v)
    for k, lo, hi in (("unset_fraction", 0.0, 0.5), ("overlap", 0.0, 0.5), ("misalign_px", 0.0, 2.0)):
        if not lo <= float(p[k]) < hi:
            raise ValueError(f"{k}: expected a number in [{lo}, {hi}), got {p[k]!r}")
        p[k] = float(p[k])
    for k in ("intensity", "ambient", "surface_shadow"):
        lo, hi = (float(x) for x in p[k])
        if not 0.0 <= lo <= hi:
            raise ValueError(f"{k}: expected a range (low, high) with 0 <= low <= high, got {p[k]!r}")
        p[k] = (lo, hi)
    return p


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(a.astype(np.float32), (0, 0), sigma).astype(np.float64)


def _lines(rng: np.random.Generator, S: int, scale: float, width: float) -> np.ndarray:
    """``(S, S)`` in [0, 1]: thin wiggly lines (the zero set of smooth noise), ``width`` in noise std units."""
    n = _blur(rng.standard_normal((S, S)), scale)
    n /= n.std() + 1e-12
    return np.exp(-0.5 * (n / width) ** 2)


def _skin_base(rng: np.random.Generator) -> tuple[np.ndarray, float, int]:
    """A subject's back-of-hand skin colour ``(3,)``, its tone and its Goldman-like group."""
    from hands.papers.rgb2hands.synthetic import SKIN_RAMP

    g = int(rng.choice(len(GOLDMAN_GROUPS), p=GOLDMAN_GROUPS[:, 2] / GOLDMAN_GROUPS[:, 2].sum()))
    tone = float(np.clip(GOLDMAN_GROUPS[g, 0] + GOLDMAN_GROUPS[g, 1] * rng.uniform(-1, 1), 0.0, 1.0))
    t = tone * (len(SKIN_RAMP) - 1)
    i = min(int(t), len(SKIN_RAMP) - 2)
    base = SKIN_RAMP[i] + (t - i) * (SKIN_RAMP[i + 1] - SKIN_RAMP[i])
    base = base * (1.0 + np.array([0.04, 0.0, -0.04]) * rng.normal())  # redness / yellowness
    return np.clip(base, 0.0, 1.0), tone, g


def _hand_albedo(
    m: AtlasMaps, rng: np.random.Generator, base: np.ndarray, palm: np.ndarray, freckles: bool
) -> np.ndarray:
    """``(S, S, 3)`` albedo of one hand (zeros outside the atlas)."""
    S = m.S
    w = m.palm_weight[..., None]
    col = (1.0 - w) * base + w * palm
    nail = base + (1.0 - base) * 0.45 * np.array([1.0, 0.85, 0.85])
    col = col + m.nail[..., None] * (nail - col)
    col = col * (1.0 - 0.25 * m.crease[..., None])  # knuckle creases
    palm_lines = _lines(rng, S, S / 10.0, 0.12) * (m.palm_weight > 0.7)
    col = col * (1.0 - 0.22 * palm_lines[..., None])
    back = (m.palm_weight < 0.3) & (m.part == 0)
    veins = _lines(rng, S, S / 14.0, 0.2) * back
    col = col * (1.0 - veins[..., None] * np.array([0.16, 0.12, 0.02]))
    if freckles:
        dots = (rng.random((S, S)) < rng.uniform(0.02, 0.06)) & (m.palm_weight < 0.4)
        col = col * (1.0 - 0.25 * dots[..., None] * np.array([1.0, 1.1, 1.3]))
    col = col * (1.0 + 0.03 * rng.standard_normal((S, S, 1)) + 0.01 * rng.standard_normal((S, S, 3)))
    return np.clip(col, 0.0, 1.0) * m.mask[..., None]


def _shading(m: AtlasMaps, rng: np.random.Generator, side: int, p: dict[str, Any]) -> tuple[np.ndarray, float]:
    """``(S, S, 3)`` smooth shading of one capture (side 0 palm up, 1 palm down) and its intensity."""
    up = np.array([0.0, -1.0, 0.0]) if side == 0 else np.array([0.0, 1.0, 0.0])  # the palm faces -y
    theta = math.radians(p["light_spread_deg"]) * math.sqrt(rng.random())
    phi = rng.uniform(0.0, 2.0 * math.pi)
    a1 = np.array([1.0, 0.0, 0.0])
    a2 = np.cross(up, a1)
    light = math.cos(theta) * up + math.sin(theta) * (math.cos(phi) * a1 + math.sin(phi) * a2)
    intensity = rng.uniform(*p["intensity"])
    ambient = rng.uniform(*p["ambient"])
    g = rng.uniform(*p["surface_shadow"])
    tint = 1.0 + p["light_tint"] * rng.standard_normal(3)
    height = m.position @ up
    lo, hi = height[m.mask].min(), height[m.mask].max()
    h = np.clip((height - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    lambert = ambient + (1.0 - ambient) * np.clip(m.normal @ light, 0.0, None)
    s = intensity * lambert * (1.0 - g * (1.0 - h) ** 2)
    return s[..., None] * tint, intensity


def _unset(rng: np.random.Generator, seen: np.ndarray, fraction: float) -> np.ndarray:
    """``(S, S)`` bool: ``fraction`` of the ``seen`` texels, as speckle plus small holes."""
    S = seen.shape[0]
    field = 0.6 * _blur(rng.standard_normal((S, S)), 1.2) / 0.23 + 0.4 * rng.standard_normal((S, S))
    n = int(round(fraction * seen.sum()))
    out = np.zeros((S, S), dtype=bool)
    if n > 0:
        idx = np.flatnonzero(seen)
        out.flat[idx[np.argsort(-field.flat[idx], kind="stable")[:n]]] = True
    return out


def _shift(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Bilinear resampling ``out(x, y) = image(x + dx, y + dy)`` of an ``(S, S, 3)`` image (edges repeated)."""
    import cv2

    S = image.shape[0]
    ys, xs = np.mgrid[0:S, 0:S].astype(np.float32)
    return cv2.remap(
        image.astype(np.float32), xs + np.float32(dx), ys + np.float32(dy), cv2.INTER_LINEAR, cv2.BORDER_REPLICATE
    ).astype(np.float64)


def _subject(m: AtlasMaps, p: dict[str, Any], seed: int, i: int) -> dict[str, Any]:
    rng = np.random.default_rng([seed, i])
    base, tone, group = _skin_base(rng)
    palm = base + (1.0 - base) * rng.uniform(0.15, 0.3) * np.array([1.0, 0.8, 0.8])
    freckles = bool(rng.random() < p["freckle_prob"] * max(tone - 0.4, 0.0) / 0.6)
    S = m.S
    albedo = np.zeros((2, S, S, 3))
    cap = np.zeros((2, 2, S, S, 3))
    valid = np.zeros((2, 2, S, S), dtype=bool)
    inten = np.zeros((2, 2))
    for h in range(2):
        albedo[h] = _hand_albedo(m, rng, base, palm, freckles)
        for side in range(2):
            shade, inten[h, side] = _shading(m, rng, side, p)
            seen = m.mask & (
                (m.palm_weight >= 0.5 - p["overlap"]) if side == 0 else (m.palm_weight <= 0.5 + p["overlap"])
            )
            img = push_pull(albedo[h] * shade, m.mask)  # the surface colour, extended past the atlas
            d = rng.uniform(-p["misalign_px"], p["misalign_px"], 2)
            img = _shift(img, d[0], d[1]) + p["noise"] * rng.standard_normal((S, S, 3))
            ok = seen & ~_unset(rng, seen, p["unset_fraction"])
            cap[h, side] = np.clip(img, 0.0, 1.0) * ok[..., None]
            valid[h, side] = ok
    return {"albedo": albedo, "captures": cap, "valid": valid, "intensity": inten, "tone": tone, "group": group}


def _build(p: dict[str, Any], seed: int, fp: str) -> Scans:
    m = atlas_maps(p["texture_px"])
    subs = [_subject(m, p, seed, i) for i in range(p["n_subjects"])]
    return _frozen(
        albedo=np.stack([s["albedo"] for s in subs]).astype(np.float32),
        captures=np.stack([s["captures"] for s in subs]).astype(np.float32),
        valid=np.stack([s["valid"] for s in subs]),
        intensity=np.stack([s["intensity"] for s in subs]).astype(np.float32),
        tone=np.array([s["tone"] for s in subs], dtype=np.float32),
        group=np.array([s["group"] for s in subs], dtype=np.int64),
        fingerprint=fp,
    )


def _frozen(**kw: Any) -> Scans:
    for k in _ARRAYS:
        kw[k] = np.ascontiguousarray(kw[k])
        kw[k].setflags(write=False)
    return Scans(**kw)


def _load(arrays: dict[str, Any], fp: str) -> Scans:
    a = arrays["albedo"]
    n, S = a.shape[0], a.shape[2]
    want = {
        "albedo": (n, 2, S, S, 3),
        "captures": (n, 2, 2, S, S, 3),
        "valid": (n, 2, 2, S, S),
        "intensity": (n, 2, 2),
        "tone": (n,),
        "group": (n,),
    }
    for k, shape in want.items():
        if arrays[k].shape != shape:
            raise ValueError(f"cached scans: {k} has shape {arrays[k].shape}, expected {shape}")
    return _frozen(**{k: arrays[k] for k in _ARRAYS}, fingerprint=fp)


def make_scans(config: Mapping[str, Any] | None = None, seed: int = 0, cache_dir: str | Path | None = None) -> Scans:
    """The synthetic scans of ``config`` (keys of :data:`SCANS_DEFAULTS`, others ignored) and ``seed``.

    Args:
        config: parameter overrides, e.g. ``{"n_subjects": 6, "texture_px": 32}``.
        seed: the data seed.
        cache_dir: the disk cache folder (None: memory cache only).

    Returns:
        the :class:`Scans` (shared and read-only: do not modify).

    Raises:
        ValueError: a parameter out of range.
    """
    from hands.data.cache import cached, fingerprint

    p = scan_params(config)
    fp = fingerprint("html_scans", SCANS_VERSION, seed=int(seed), **p)
    return cached(
        cache_dir,
        fp,
        lambda: _build(p, int(seed), fp),
        lambda s: {k: getattr(s, k) for k in _ARRAYS},
        _load,
        required=_ARRAYS,
    )
