"""Peak memory of the chapter-4 data in the ``full`` profile (what ``hands reproduce 4.1 4.2 4.3 --profile full``
loads), without training.

Loads the data of every distinct ``data`` configuration of Tables 4.1-4.3 at the full profile's sizes (NYU-like
8000, HANDID-like 2400, HIM-like 8000 training frames, 1000 + 500 test frames), one after the other in one process
as the rows of one invocation do (sets are shared through :data:`hands.data.cache.MEMORY`), and draws a few
augmented training batches and evaluation batches of each. Prints the sizes and the peak RSS.

Run (the first run generates the cache, ~5 min on one core; later runs read it):
``/usr/bin/time -v python benchmarks/mem_modelloss_data.py --cache .hands/cache``
"""

from __future__ import annotations

import argparse
import resource
import time

import torch

from hands.data.cache import MEMORY
from hands.papers.modelloss.batches import eval_batches, mixed_batches
from hands.papers.modelloss.config import DATA, TRAIN
from hands.papers.modelloss.data import load_data

FULL = {"n_train": 8000, "n_handid": 2400, "n_him": 8000, "n_test": 1000, "n_him_test": 500}
VARIANTS = {  # the data overrides of the rows of Tables 4.1-4.3
    "default": {},
    "w.o. HANDID": {"handid": False},
    "+HIM": {"him": True},
    "HIM only (Fig. 4.8)": {"train_set": "him", "handid": False},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default=None, help="data cache folder (default: none, generate in memory)")
    ap.add_argument("--batches", type=int, default=5, help="training batches drawn per configuration")
    args = ap.parse_args()
    torch.set_num_threads(1)
    for name, override in VARIANTS.items():
        t = time.perf_counter()
        data = load_data({**DATA, **FULL, **override}, "builtin", args.cache, None)
        sets = {**data.train, "test": data.test, "him_test": data.him_test}
        stream = mixed_batches(data, DATA, TRAIN["batch_size"], 0, "lab6", TRAIN["n_image_gaussians"], 20.0)
        for i in range(args.batches):
            stream.batch(i)
        for _, _ in zip(range(2), eval_batches(data.test, TRAIN["batch_size"]), strict=False):
            pass
        sizes = ", ".join(f"{k} {len(v)}" for k, v in sets.items())
        mb = sum(v.nbytes for v in sets.values()) / 2**20
        print(f"{name:20s} {sizes}: {mb:.0f} MiB of arrays ({time.perf_counter() - t:.1f} s)")
    print(f"shared in memory: {len(MEMORY)} sets, {MEMORY.nbytes / 2**20:.0f} MiB")
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.2f} GiB")


if __name__ == "__main__":
    main()
