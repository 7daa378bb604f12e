"""What a cache's content digest costs: ``python benchmarks/cache_digest.py [--mib 512]``.

Writes one ``.npy`` cache of ``--mib`` MiB through :func:`geo_transfer.data.pairs.images.atomic_save_npy` (which
hashes while writing) and ``np.save``, then reads it as a run does: the digest check of a new process
(:func:`~geo_transfer.data.pairs.images._load_cached`) beside a plain read of every byte, and hashlib's other
digests on the same file. Times are one run's; compare the ratios, which hold on a loaded machine too.
"""

from __future__ import annotations

import argparse
import hashlib
import tempfile
import time
from pathlib import Path

import numpy as np

from geo_transfer.data.pairs import images


def _time(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mib", type=int, default=512)
    args = parser.parse_args()
    n = args.mib * 2**20 // (224 * 224 * 3)
    array = np.random.default_rng(0).integers(0, 256, (n, 224, 224, 3), dtype=np.uint8)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "t-0.npy"
        plain = Path(d) / "plain.npy"
        t_plain = _time(lambda: np.save(plain, array))
        t_save = _time(lambda: images.atomic_save_npy(path, array))
        mib = path.stat().st_size / 2**20
        t_read = _time(lambda: np.load(path, mmap_mode="r").sum(dtype=np.uint64))

        def check() -> None:
            images._checked.clear()  # as a new process
            assert images._load_cached(path, array.shape) is not None

        t_check = _time(check)
        print(f"{mib:.0f} MiB cache ({n} images of 224x224):")
        print(f"  write  np.save {t_plain:.2f} s, atomic_save_npy with {images.CACHE_DIGEST} {t_save:.2f} s "
              f"(x{t_save / t_plain:.2f})")
        print(f"  read   every byte {t_read:.2f} s, the digest check {t_check:.2f} s (x{t_check / t_read:.2f}), "
              f"{mib / t_check:.0f} MiB/s")
        for name in ("sha256", "blake2b", "sha1", "md5"):
            with open(path, "rb") as f:
                t = _time(lambda f=f, name=name: hashlib.file_digest(f, name))
            print(f"  {name:<8} {mib / t:.0f} MiB/s")


if __name__ == "__main__":
    main()
