"""The descriptor store: a run's encoded keyframes, written once in chunks and reused by every run
over the same descriptor and dataset.

A store is keyed by a content hash of everything that determines the vectors (the descriptor's
configuration, its fitted state, the dataset's configuration and the keyframes), so a sweep over
indexes and filters encodes once, and a killed run resumes from its last complete chunk. Each chunk
holds the vectors (dense rows or a CSR matrix) and the per-frame decode and encode times measured
when it was made, so a run that reuses it still reports real encoding costs (marked as reused).
Every chunk's SHA-256 is checked on load; a bad chunk is re-encoded with a warning, never used.
Runs that need the same chunk at the same time (two jobs of a sweep) share the work: a process
encodes a chunk only while it holds that chunk's lock (:meth:`DescriptorStore.claim`, ``fcntl``,
released by the kernel when the process dies, SIGKILL included), and the others take other chunks
or wait and read it.

``python -m lcdzoo.store size`` reports what the store holds; ``python -m lcdzoo.store prune``
removes entries (all, or those not used for some days).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import json
import os
import shutil
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lcdzoo.atomic import write_bytes_atomic, write_text_atomic
from lcdzoo.cache import cache_root, content_key

CHUNK = 256  # keyframes per chunk: a killed run loses at most this many encodings
#: descriptor facts that do not change the vectors (where the fitted state lives, how many threads)
VOLATILE_INFO = ("cache", "threads", "device_name", "runtime", "compile", "channels_last", "featureless_frames")


@dataclass
class Chunk:
    vectors: Any  # (n, d) float32 or a CSR matrix
    decode_ms: np.ndarray
    encode_ms: np.ndarray


def stable(obj: Any, volatile: tuple[str, ...] = VOLATILE_INFO) -> Any:
    """``obj`` without the ``volatile`` keys, recursively (for the store key and other content keys)."""
    if isinstance(obj, dict):
        return {k: stable(v, volatile) for k, v in obj.items() if k not in volatile}
    if isinstance(obj, (list, tuple)):
        return [stable(v, volatile) for v in obj]
    return obj


def store_key(descriptor_config: Any, descriptor_info: dict[str, Any], provider: str, dataset_config: Any,
              dataset_info: dict[str, Any], keyframes: np.ndarray) -> str:
    """What determines a run's vectors: the descriptor (config, fitted state as its info() reports it, the
    package and version that made it), the dataset (config and facts) and the keyframes."""
    return content_key("descriptors-v1", descriptor_config, stable(descriptor_info), provider, dataset_config,
                       stable(dataset_info), hashlib.sha256(np.asarray(keyframes, np.int64).tobytes()).hexdigest(),
                       length=24)


class DescriptorStore:
    """The chunks of one key under ``$LCDZOO_CACHE/descriptors/<key>/``."""

    def __init__(self, key: str, kind: str, n: int, chunk: int | None = None, root: Path | None = None):
        self.key, self.kind, self.n, self.chunk = key, kind, int(n), int(chunk or CHUNK)
        self.folder = (root or cache_root() / "descriptors") / key
        self.reencoded: list[int] = []  # chunks found damaged and made again

    @property
    def n_chunks(self) -> int:
        return (self.n + self.chunk - 1) // self.chunk

    def rows(self, c: int) -> range:
        return range(c * self.chunk, min((c + 1) * self.chunk, self.n))

    def _path(self, c: int) -> Path:
        return self.folder / f"chunk-{c:06d}.npz"

    @contextlib.contextmanager
    def claim(self, c: int, wait: bool) -> Iterator[bool]:
        """Hold chunk ``c``'s lock while encoding it (yields False when another process holds it and
        ``wait`` is false). The lock dies with its process, so a killed encoder never blocks a rerun."""
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.folder / f"chunk-{c:06d}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            except BlockingIOError:
                yield False
                return
            yield True
        finally:
            os.close(fd)  # closing releases the lock

    def load(self, c: int) -> Chunk | None:
        """Chunk ``c`` if it was written whole and its digest matches; a damaged one is removed (warning)."""
        path = self._path(c)
        digest_path = path.with_suffix(".sha256")
        if not path.is_file() or not digest_path.is_file():
            return None
        data = path.read_bytes()
        expected = digest_path.read_text().strip()
        try:
            if hashlib.sha256(data).hexdigest() != expected:
                raise ValueError("its SHA-256 differs from the one written with it")
            chunk = self._decode(np.load(io.BytesIO(data), allow_pickle=False))
            if chunk.decode_ms.shape != (len(self.rows(c)),):
                raise ValueError(f"it holds {chunk.decode_ms.shape[0]} frames, expected {len(self.rows(c))}")
        except Exception as exc:  # a damaged file raises many kinds of error: all mean "make it again"
            warnings.warn(f"lcdzoo: the stored descriptors {path} are damaged ({exc}); re-encoding those frames",
                          stacklevel=2)
            path.unlink(missing_ok=True)
            digest_path.unlink(missing_ok=True)
            self.reencoded.append(c)
            return None
        os.utime(self.folder)  # last use, for `prune --older-than`
        return chunk

    def save(self, c: int, chunk: Chunk) -> None:
        """Write chunk ``c`` atomically, its digest after it (a chunk without a digest is not complete)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        meta = self.folder / "meta.json"
        if not meta.is_file():
            write_text_atomic(meta, json.dumps({"key": self.key, "kind": self.kind, "n": self.n, "chunk": self.chunk,
                                                "created": time.strftime("%Y-%m-%dT%H:%M:%S")}) + "\n")
        buf = io.BytesIO()
        np.savez(buf, **self._encode(chunk))
        data = buf.getvalue()
        write_bytes_atomic(self._path(c), data)
        write_text_atomic(self._path(c).with_suffix(".sha256"), hashlib.sha256(data).hexdigest() + "\n")

    def _encode(self, chunk: Chunk) -> dict[str, np.ndarray]:
        out = {"decode_ms": np.asarray(chunk.decode_ms, np.float64), "encode_ms": np.asarray(chunk.encode_ms, np.float64)}
        if self.kind == "bow":
            m = chunk.vectors.tocsr()
            out.update(data=m.data, indices=m.indices, indptr=m.indptr, shape=np.asarray(m.shape, np.int64))
        else:
            out["vectors"] = np.asarray(chunk.vectors)
        return out

    def _decode(self, z: Any) -> Chunk:
        if self.kind == "bow":
            import scipy.sparse as sp

            vectors = sp.csr_matrix((z["data"], z["indices"], z["indptr"]), shape=tuple(int(v) for v in z["shape"]))
        else:
            vectors = z["vectors"]
        return Chunk(vectors, z["decode_ms"], z["encode_ms"])


# --- size report and prune ------------------------------------------------------------------------


def entries(root: Path | None = None) -> list[tuple[Path, int, float]]:
    """(folder, bytes, last use as a POSIX time) of every store entry."""
    root = root or cache_root() / "descriptors"
    if not root.is_dir():
        return []
    out = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        size = sum(f.stat().st_size for f in folder.iterdir() if f.is_file())
        out.append((folder, size, folder.stat().st_mtime))
    return out


def prune(older_than_days: float | None = None, root: Path | None = None) -> list[Path]:
    """Remove every entry (``older_than_days=None``) or those unused for longer; returns what was removed."""
    cutoff = None if older_than_days is None else time.time() - older_than_days * 86400
    removed = []
    for folder, _, used in entries(root):
        if cutoff is None or used < cutoff:
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB"


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m lcdzoo.store", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("size", help="what the descriptor store holds, entry by entry")
    pr = sub.add_parser("prune", help="remove store entries")
    group = pr.add_mutually_exclusive_group(required=True)
    group.add_argument("--all", action="store_true", help="every entry")
    group.add_argument("--older-than", type=float, metavar="DAYS", help="entries not used for DAYS days")
    args = parser.parse_args(argv)
    root = cache_root() / "descriptors"
    if args.command == "size":
        rows = entries(root)
        for folder, size, used in rows:
            print(f"{_mib(size):>12}  last used {time.strftime('%Y-%m-%d %H:%M', time.localtime(used))}  {folder.name}")
        print(f"{_mib(sum(r[1] for r in rows)):>12}  in {len(rows)} entries under {root}")
        return 0
    removed = prune(None if args.all else args.older_than, root)
    freed = "" if not removed else f" ({', '.join(p.name for p in removed[:3])}{', ...' if len(removed) > 3 else ''})"
    print(f"removed {len(removed)} entries from {root}{freed}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
