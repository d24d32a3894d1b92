"""faiss_flat's stream on a dataset's captured vectors: memory, add and retrieve times per precision.

    .venv/bin/python benchmarks/bench_flat_memory.py /tmp/presets/world.npz   # from capture_vectors.py

Rows: ``precision=fp32``; ``auto`` (the bf16 copy built by the first query that takes the bf16 path);
and ``auto`` with the copy built at every add, as faiss_flat did before (emulated by asking for it
after each add). Each row says whether its ids and score bits equal the fp32 stream's.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from lcdzoo_faiss.flat import FaissFlat, FlatConfig

from lcdzoo.threads import limit_threads


def run(x: np.ndarray, max_ids: np.ndarray, k: int, cfg: dict, eager: bool):
    index = FaissFlat(FlatConfig(**cfg))
    add, ret, out = [], [], []
    for i in range(len(x)):
        if max_ids[i] > 0:
            t = time.perf_counter()
            out.append(index.search(x[i : i + 1], k, int(max_ids[i])))
            ret.append(time.perf_counter() - t)
        t = time.perf_counter()
        index.add(x[i : i + 1])
        if eager and index.precision == "bf16":
            index._bf16()  # the former behaviour: the copy kept from the first add on
        add.append(time.perf_counter() - t)
    return index, np.array(add) * 1e3, np.array(ret) * 1e3, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path)
    ap.add_argument("--threads", type=int, default=0)
    a = ap.parse_args()
    z = np.load(a.data)
    x, max_ids, k = z["vectors"], z["max_ids"], int(z["k"])
    rows = [("fp32", {"precision": "fp32"}, False), ("auto (copy on first bf16 query)", {}, False),
            ("auto, copy from the first add (before)", {}, True)]
    with limit_threads(a.threads) as threads:
        print(f"{a.data}: {x.shape[0]} x {x.shape[1]}, K = {k}, threads {threads}, load {os.getloadavg()[0]:.1f}")
        res = {name: run(x, max_ids, k, cfg, eager) for name, cfg, eager in rows}
    ref = res["fp32"][3]
    for name, (index, add, ret, out) in res.items():
        same = all(np.array_equal(p[1], q[1]) and np.array_equal(p[0].view(np.int32), q[0].view(np.int32))
                   for p, q in zip(out, ref, strict=True))
        info = index.info()
        print(f"{name:<40} memory {index.memory_bytes() / 1e6:6.1f} MB  add p50 {np.median(add):.3f} ms  "
              f"retrieve p50 {np.median(ret):.3f} p95 {np.percentile(ret, 95):.3f} ms  precision {info['precision']} "
              f"bf16_queries {info['bf16_queries']}  identical {same}")


if __name__ == "__main__":
    main()
