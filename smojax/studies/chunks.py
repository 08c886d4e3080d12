"""Chunk files and the manifest of a sweep output directory (host side, atomic writes).

``DIR/manifest.json`` names the sweep (digest of its file), its shape and chunking;
``DIR/chunks/chunk_NNNNN.npz`` holds one chunk's metrics, status and setting numbers.
Every file is written to a temporary name and renamed, so a killed run never leaves a
half-written chunk under its final name.
"""

from __future__ import annotations

import glob
import json
import os

import numpy as np

def chunk_path(out: str, c: int) -> str:
    """Path of chunk ``c``'s file under the output directory ``out``."""
    return os.path.join(out, "chunks", f"chunk_{c:05d}.npz")


def write_npz_atomic(path: str, arrays: dict):
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def remove_stale_tmp(out: str, chunks) -> None:
    """Delete half-written files a killed run left for chunks this run will write.

    Only chunks of this shard are touched, so shards sharing ``out`` never race.
    """
    for c in chunks:
        for tmp in glob.glob(glob.escape(chunk_path(out, c)) + ".*.tmp"):
            try:
                os.remove(tmp)
            except FileNotFoundError:
                pass


def write_json_atomic(path: str, obj) -> None:
    """Write ``obj`` as JSON to ``path`` through a temporary file and a rename."""
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2)
    os.replace(tmp, path)


def manifest(sw, chunk_size: int) -> dict:
    """The manifest of a :class:`~smojax.studies.plan.Sweep` cut into chunks of ``chunk_size``."""
    from smojax.studies.plan import chunk_block
    from smojax.studies.plan import n_chunks as count

    n_chunks = count(sw, chunk_size)
    return {
        "name": sw.spec.name,
        "digest": sw.digest,
        "size": sw.size,
        "shape": list(sw.spec.shape),
        "dims": [g for g, _ in sw.spec.groups],
        "chunk_size": chunk_size,
        "chunk_shape": list(chunk_block(sw, chunk_size)),
        "n_chunks": n_chunks,
    }


def load_chunks(out: str, n_chunks: int) -> dict[str, np.ndarray]:
    """The chunk files ``0 .. n_chunks-1`` joined, settings in row-major order."""
    parts = []
    for c in range(n_chunks):
        with np.load(chunk_path(out, c)) as z:
            parts.append({k: z[k] for k in z.files})
    keys = [k for k in parts[0] if k != "traj.t"]
    merged = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    order = np.argsort(merged["rows"], kind="stable")  # chunks are blocks: put settings in row-major order
    merged = {k: v[order] for k, v in merged.items()}
    if "traj.t" in parts[0]:
        merged["traj.t"] = parts[0]["traj.t"]
    return merged
