"""Tracking many sequences on several cores: a pool of worker processes, each running the fitter on one core.

The fitter's frame loop is dominated by small operations (a few hundred per LM iteration), so torch's intra-op
threads barely help it (``benchmarks/bench_rgb2hands_fit.py``: 2 threads cut a batch-16 frame by ~15 %). What
does scale is running independent sequences on independent cores: :class:`TrackerPool` keeps ``workers``
processes (``spawn``, one torch thread each), gives each a copy of the model once, and splits every
:meth:`TrackerPool.track` call's sequences between them (longest first, to the least-loaded worker); each worker
tracks its share as one batch with :func:`~hands.papers.rgb2hands.fitter.track_sequences`. The results are those
of ``track_sequences`` on the same shares (tested), and those of one batch of all the sequences to float32
rounding: the LM steps, damping and acceptance are per problem, so a sequence's fit does not depend on which
sequences share its batch, except through the batch size's effect on the summation order of batched products
(1e-7 m on the benchmark's 16 sequences).

Example:
    >>> with TrackerPool(model, FitterConfig(), workers=2) as pool:  # doctest: +SKIP
    ...     results = pool.track(net_outs, K, inits=inits)
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from hands.papers.rgb2hands.fitter import NET_FIELDS, FitResult, FitterConfig, _arrays

_STATE: dict = {}


def _init_worker(model_bytes: bytes, threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    _STATE["model"] = pickle.loads(model_bytes)
    _STATE["trackers"] = {}


def _track_share(config: FitterConfig, arrays: list[dict], K: np.ndarray, inits: list | None) -> list[FitResult]:
    from hands.papers.rgb2hands.fitter import Tracker, track_sequences

    model = _STATE["model"]
    key = repr(config)
    tracker = _STATE["trackers"].get(key)
    if tracker is None:
        tracker = _STATE["trackers"][key] = Tracker(model, config)
    return track_sequences(arrays, K, config, model, inits=inits, tracker=tracker)


def split_sequences(lengths: list[int], workers: int) -> list[list[int]]:
    """Sequence indices per worker: longest first, each to the worker with the fewest frames so far (ties: the
    lower worker); workers that get nothing are left out. Within a share the indices are ascending."""
    if workers < 1:
        raise ValueError(f"split_sequences: workers must be >= 1, got {workers}")
    load = [0] * workers
    shares: list[list[int]] = [[] for _ in range(workers)]
    for i in sorted(range(len(lengths)), key=lambda i: (-lengths[i], i)):
        w = min(range(workers), key=lambda w: (load[w], w))
        shares[w].append(i)
        load[w] += lengths[i]
    return [sorted(s) for s in shares if s]


class TrackerPool:
    """``workers`` processes tracking sequences in parallel (module docstring).

    Args:
        model: the :class:`~hands.models.two_hands.TwoHandModel` (pickled to each worker once).
        config: the default :class:`~hands.papers.rgb2hands.fitter.FitterConfig` of :meth:`track`.
        workers: processes (default: the CPUs this process may use).
        threads: torch threads per worker (1: one core each).
    """

    def __init__(self, model, config: FitterConfig, workers: int | None = None, threads: int = 1) -> None:
        if workers is None:
            workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        n = int(workers)
        if n < 1 or threads < 1:
            raise ValueError(f"TrackerPool: workers and threads must be >= 1, got {n}, {threads}")
        self.workers = n
        self.config = config
        # plain pickle bytes: multiprocessing's own pickler would move the model's tensors into shared memory in
        # place (torch's reduction), freeing the memory that numpy views of them (e.g. a Tracker's faces) point to
        self._ex = ProcessPoolExecutor(
            n, mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=(pickle.dumps(model), threads)
        )

    def track(
        self, net_outs: list, K, config: FitterConfig | None = None, inits: list | None = None
    ) -> list[FitResult]:
        """:func:`~hands.papers.rgb2hands.fitter.track_sequences` of every sequence, the shares in parallel.

        Args and returns as ``track_sequences`` (``net_outs``: per sequence a ``NetOutput`` or a dict of its
        arrays; one :class:`FitResult` per sequence, in the input order). The ``runtime_ms`` of a result is its
        worker's time per frame of its share.
        """
        cfg = config or self.config
        if inits is not None and len(inits) != len(net_outs):
            raise ValueError(f"TrackerPool.track: {len(inits)} inits for {len(net_outs)} sequences")
        arrays = [dict(zip(NET_FIELDS, _arrays(no), strict=True)) for no in net_outs]
        shares = split_sequences([len(a["seg_prob"]) for a in arrays], self.workers)
        k = np.asarray(K, dtype=np.float64)
        futures = [
            self._ex.submit(
                _track_share, cfg, [arrays[i] for i in s], k, None if inits is None else [inits[i] for i in s]
            )
            for s in shares
        ]
        out: list[FitResult | None] = [None] * len(net_outs)
        for s, fut in zip(shares, futures, strict=True):
            for i, res in zip(s, fut.result(), strict=True):
                out[i] = res
        return out  # type: ignore[return-value]

    def close(self) -> None:
        """Stop the workers."""
        self._ex.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> TrackerPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
