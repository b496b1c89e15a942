"""The datasets of the chapter-4 paper: what a ``data`` configuration loads, and the real NYU data in its format.

:func:`load_data` builds the training sources (NYU-like or HIM-like, plus HANDID-like / HIM-like as the
``data`` config asks), the NYU-like test set (or the real NYU test split with ``--data``) and the HIM-like
test set, each through the fingerprinted cache (:func:`hands.data.cache.cached`: on disk, and in memory for the
other rows of the same invocation). :func:`nyu_from_folder` pre-processes the real NYU dataset
(:mod:`hands.data.nyu`) into a :class:`~hands.papers.modelloss.depthset.DepthSet`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hands.data.depth import CROP_SIZE
from hands.errors import HandsError
from hands.papers.modelloss.depthset import DepthSet, cached_depthset, quantize_dmm
from hands.papers.modelloss.synthetic import fingerprint, handid_like, him_like, nyu_like

__all__ = ["NYU_TEST_SUBJECT_SPLIT", "ModellossData", "load_data", "nyu_from_folder"]


@dataclass
class ModellossData:
    """The datasets of one ``data`` configuration.

    Attributes:
        train: source name (``"nyu"``, ``"handid"``, ``"him"``) -> training frames.
        test: NYU(-like) test frames (subjects 1 and 2).
        him_test: HIM-like test frames (MDPC evaluation).
    """

    train: dict[str, DepthSet]
    test: DepthSet
    him_test: DepthSet

    @property
    def fingerprint(self) -> str:
        """16-hex-digit hash of the fingerprints of every set (log it with each run)."""
        parts = [f"{k}={v.fingerprint}" for k, v in sorted(self.train.items())]
        parts += [f"test={self.test.fingerprint}", f"him_test={self.him_test.fingerprint}"]
        return hashlib.sha256(";".join(parts).encode()).hexdigest()[:16]


def _cfg(data_cfg: Mapping[str, Any], key: str, kind: type) -> Any:
    if key not in data_cfg:
        raise HandsError(f"data.{key}: missing from the data configuration")
    value = data_cfg[key]
    if kind is int and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0):
        raise HandsError(f"data.{key}: expected an integer >= 0, got {value!r}")
    if kind is bool and not isinstance(value, bool):
        raise HandsError(f"data.{key}: expected true or false, got {value!r}")
    return value


def load_data(
    data_cfg: Mapping[str, Any],
    hand_model: str = "builtin",
    cache_dir: str | Path | None = None,
    data_dir: str | Path | None = None,
) -> ModellossData:
    """Build (or read from the cache) the datasets of a ``data`` configuration.

    Args:
        data_cfg: the ``data`` section (:data:`hands.papers.modelloss.config.DATA` keys).
        hand_model: hand model source used to render the synthetic frames.
        cache_dir: cache folder (None: no cache).
        data_dir: the real NYU dataset folder (``--data``): NYU training and test frames come from it
            (``n_train`` / ``n_test`` frames evenly spaced over each split); HANDID- and HIM-like data stay
            synthetic.

    Returns:
        :class:`ModellossData`.

    Raises:
        HandsError: a bad configuration value; DataError: a bad NYU folder.
    """
    train_set = data_cfg.get("train_set", "nyu")
    if train_set not in ("nyu", "him"):
        raise HandsError(f"data.train_set: expected 'nyu' or 'him', got {train_set!r}")
    seed = _cfg(data_cfg, "seed", int)
    noise = _cfg(data_cfg, "noise", bool)
    common = {"seed": seed, "noise": noise, "hand_model": hand_model, "cache_dir": cache_dir}
    train: dict[str, DepthSet] = {}
    if train_set == "nyu":
        n_train = _cfg(data_cfg, "n_train", int)
        if data_dir is not None:
            train["nyu"] = nyu_from_folder(data_dir, "train", n=n_train, cache_dir=cache_dir)
        else:
            train["nyu"] = nyu_like(n_train, split="train", **common)
    if _cfg(data_cfg, "handid", bool):
        train["handid"] = handid_like(_cfg(data_cfg, "n_handid", int), **common)
    if train_set == "him" or _cfg(data_cfg, "him", bool):
        train["him"] = him_like(_cfg(data_cfg, "n_him", int), split="train", **common)
    n_test = _cfg(data_cfg, "n_test", int)
    if data_dir is not None:
        test = nyu_from_folder(data_dir, "test", n=n_test, cache_dir=cache_dir)
    else:
        test = nyu_like(n_test, split="test", **common)
    him_test = him_like(_cfg(data_cfg, "n_him_test", int), split="test", **common)
    return ModellossData({k: v for k, v in train.items() if len(v)}, test, him_test)


NYU_TEST_SUBJECT_SPLIT = 2440  # NYU test frames 0..2439 are subject 1, the rest subject 2 (see nyu_from_folder)


def _nyu_fingerprint(nyu: Any, index: np.ndarray) -> str:
    h = hashlib.sha256()
    h.update((nyu.split_dir / "joint_data.mat").read_bytes())
    for i in index:
        p = nyu.depth_path(int(i))
        h.update(f"{p.name}:{p.stat().st_size};".encode())
    return fingerprint("nyu_from_folder", files=h.hexdigest(), kinect=nyu.kinect, index=index.tolist())


def _even_subset(total: int, n: int | None) -> np.ndarray:
    if n is None or n >= total:
        return np.arange(total)
    return np.unique(np.linspace(0, total - 1, int(n)).round().astype(np.int64))


def nyu_from_folder(
    root: str | Path,
    split: str = "test",
    n: int | None = None,
    cache_dir: str | Path | None = None,
    kinect: int = 1,
) -> DepthSet:
    """The real NYU dataset (:func:`hands.data.nyu.load_nyu`), pre-processed into a :class:`DepthSet`.

    Labels are the 21 keypoints of the All-21 mapping (:mod:`hands.data.nyu`), all 3-D; the cube is centred on
    their mean, then re-centred (:func:`hands.data.depth.preprocess_depth`). Subjects: ``train`` = 0; ``test``:
    frames ``0..2439`` subject 1, the rest subject 2 (the NYU test set holds two users, the first 2440 frames
    the first one: M. Oberweger, github.com/moberweger/deep-prior-pp issue #4, as used by DeepPrior++).
    ``bone_lengths`` come from the 21 keypoints, ``betas`` and ``theta`` are NaN.

    Args:
        root: dataset folder holding ``train/`` and ``test/``.
        split: ``"train"`` or ``"test"``.
        n: keep ``n`` frames evenly spaced over the split (all by default).
        cache_dir: cache folder for the pre-processed frames (None: no cache).
        kinect: Kinect index (1 = front view).

    Returns:
        :class:`DepthSet` with ``source = "nyu"``.

    Raises:
        DataError: missing / malformed folder or files (one line naming the file).
    """
    from hands.data.depth import preprocess_depth
    from hands.data.nyu import load_nyu

    nyu = load_nyu(root, split, kinect=kinect)
    index = _even_subset(len(nyu), n)
    fp = _nyu_fingerprint(nyu, index)

    def build() -> DepthSet:
        from hands.models.skeleton import BONES

        kp_all = nyu.keypoints21
        m = len(index)
        depth_dmm = np.zeros((m, CROP_SIZE, CROP_SIZE), np.uint16)
        K, centre = np.zeros((m, 3, 3)), np.zeros((m, 3))
        for k, i in enumerate(index):
            crop = preprocess_depth(nyu.depth(int(i)), nyu.K, kp_all[i].mean(axis=0))
            t = crop.transform
            d = np.where(crop.depth < 1.0, t.centre_mm + crop.depth.astype(np.float64) * t.cube_mm / 2.0, 0.0)
            depth_dmm[k], K[k], centre[k] = quantize_dmm(d), t.K_crop, t.centre_m
        kp = kp_all[index]
        parents, children = [p for p, _ in BONES], [c for _, c in BONES]
        if split == "train":
            subject = np.zeros(m, dtype=np.int64)
        else:
            subject = np.where(index < NYU_TEST_SUBJECT_SPLIT, 1, 2).astype(np.int64)
        ds = DepthSet(
            depth_dmm=depth_dmm,
            K=K,
            centre=centre,
            keypoints=kp.copy(),
            keypoints_true=kp.copy(),
            label3d=np.ones((m, 21), bool),
            label2d=np.zeros((m, 21), bool),
            rays=kp / np.linalg.norm(kp, axis=-1, keepdims=True),
            subject=subject,
            bone_lengths=np.linalg.norm(kp[:, children] - kp[:, parents], axis=-1),
            betas=np.full((m, 10), np.nan),
            theta=np.full((m, 26), np.nan),
            source="nyu",
            fingerprint=fp,
        )
        ds.check()
        return ds

    return cached_depthset(cache_dir, fp, build)
