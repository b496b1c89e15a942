"""Bone-length clustering F1 (chapter 4, Table 4.2).

"The 20 bone lengths of the hand are treated as a 20-dimensional vector and k-means clustering with k = 2 is
used to identify the two subjects in the test set of the NYU dataset. [...] the F1 scores (defined as
2 precision recall / (precision + recall)) of the two clusters is shown" (Sec. 4.3.3).

k-means is run with scikit-learn (``KMeans(n_clusters=k, n_init=10, random_state=seed)``: deterministic), on
the raw bone lengths (no standardisation; the thesis mentions none). Clusters are matched to subjects by
the assignment that maximises the number of correctly clustered frames (Hungarian algorithm on the k x k
confusion matrix), then each subject's F1 is computed against its matched cluster.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from hands.metrics._utils import as_f64
from hands.models.keypoints import KEYPOINT_PARENTS, bone_lengths  # the hand's tree and bones have one home

__all__ = ["KEYPOINT_PARENTS", "bone_lengths", "cluster_f1", "kmeans_subject_f1"]


def cluster_f1(labels: Any, clusters: Any) -> dict[Any, float]:
    """Per-subject F1 of a clustering after the best one-to-one cluster <-> subject matching.

    Args:
        labels: ``(N,)`` subject id per frame (k distinct values).
        clusters: ``(N,)`` cluster id per frame (at most k distinct values).

    Returns:
        subject id -> F1 in ``[0, 1]``, ordered by sorted subject id.

    Example:
        >>> cluster_f1(["A", "A", "B", "B"], [1, 1, 0, 1])  # cluster 1 is A's, cluster 0 is B's
        {'A': 0.8, 'B': 0.6666666666666666}
    """
    y = np.asarray(labels)
    c = np.asarray(clusters)
    if y.ndim != 1 or y.shape != c.shape:
        raise ValueError(f"labels and clusters: expected equal (N,) shapes, got {y.shape} and {c.shape}")
    subjects, yi = np.unique(y, return_inverse=True)
    cids, ci = np.unique(c, return_inverse=True)
    k = max(len(subjects), len(cids))
    conf = np.zeros((k, k), dtype=np.int64)  # conf[subject, cluster]
    np.add.at(conf, (yi, ci), 1)
    rows, cols = linear_sum_assignment(-conf)
    match = dict(zip(rows.tolist(), cols.tolist(), strict=True))
    out = {}
    for s_idx, s in enumerate(subjects.tolist()):
        tp = conf[s_idx, match[s_idx]]
        predicted = conf[:, match[s_idx]].sum()
        actual = conf[s_idx].sum()
        out[s] = float(2.0 * tp / (predicted + actual)) if predicted + actual else 0.0  # = 2PR/(P+R)
    return out


def kmeans_subject_f1(bone_length_vectors: Any, subject_ids: Any, seed: int = 0, n_init: int = 10) -> dict[Any, float]:
    """Table 4.2: k-means (k = number of subjects, 2 for NYU) on bone-length vectors, F1 per subject.

    Args:
        bone_length_vectors: ``(N, 20)`` bone lengths per frame (any unit; e.g. from :func:`bone_lengths`).
        subject_ids: ``(N,)`` true subject per frame.
        seed: k-means ``random_state``.
        n_init: number of k-means initialisations (best inertia kept).

    Returns:
        subject id -> F1 (e.g. ``{1: 1.0, 2: 1.0}`` for perfectly separated subjects).
    """
    from sklearn.cluster import KMeans  # lazy: keeps `import hands.metrics` light

    x = as_f64(bone_length_vectors, "bone_length_vectors")
    y = np.asarray(subject_ids)
    if x.ndim != 2 or y.shape != (x.shape[0],):
        raise ValueError(f"bone_length_vectors (N, D) and subject_ids (N,): got {x.shape} and {y.shape}")
    k = len(np.unique(y))
    if k < 2 or x.shape[0] < k:
        raise ValueError(f"subject_ids: need at least 2 subjects and N >= k, got k={k}, N={x.shape[0]}")
    clusters = KMeans(n_clusters=k, n_init=n_init, random_state=seed).fit_predict(x)
    return cluster_f1(y, clusters)
