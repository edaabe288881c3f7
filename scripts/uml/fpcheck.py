"""Floating-point determinism check for the UML harness self-test.

    python fpcheck.py ref FILE     compute results on the host, write hashes to FILE
    python fpcheck.py check FILE   recompute (inside the guest) and compare: PASS/FAIL lines

The workload uses numpy's SIMD-dispatched loops (AVX2/AVX-512 where the CPU
has them), OpenBLAS matrix products and LAPACK, several Python threads
running BLAS/ufunc work at once, and a multiprocessing pool.  Results
are compared bit for bit (SHA-256 of the raw bytes): any FP/SIMD state lost or
leaked across context switches in the guest kernel changes them.

Not part of the driveline_rt package; used only by scripts/uml-run --self-test.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import threading

# One BLAS thread on host and guest: OpenBLAS caps its thread count at the
# number of CPUs (the guest has one), and LAPACK results (solve, eig) depend on
# the thread count.  Concurrency comes from the Python threads and processes
# below instead.  Must be set before numpy is imported.
os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["OMP_NUM_THREADS"] = "1"

import numpy as np


def _h(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _thread_work(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((256, 256))
    for _ in range(6):
        x = np.tanh(x @ x.T / 256.0) + np.sin(x) * np.float64(1e-3)
    return x


def _proc_work(seed: int) -> str:
    return _h(_thread_work(seed))


def compute() -> dict[str, str]:
    rng = np.random.default_rng(20240601)
    a = rng.standard_normal((384, 384))
    b = rng.standard_normal((384, 384))
    a32, b32 = a.astype(np.float32), b.astype(np.float32)
    out = {
        "matmul_f64": _h(a @ b),
        "matmul_f32": _h(a32 @ b32),
        "solve_f64": _h(np.linalg.solve(a, b[:, :8])),
        "eigvalsh_f64": _h(np.linalg.eigvalsh(a + a.T)),
        "fft2": _h(np.fft.fft2(a)),
        "ufunc_f64": _h(np.exp(a) + np.sin(b) * np.sqrt(np.abs(a)) - np.log1p(np.abs(b))),
        "ufunc_f32": _h(np.exp(a32) * np.cos(b32) + np.tanh(a32 * b32)),
        "reduce": _h(np.array([a.sum(), a32.sum(), np.abs(b).max(), (a * b).mean()])),
        "int_simd": _h((rng.integers(0, 1 << 30, 1 << 16) * 2654435761) % 1000003),
    }
    # Python threads doing GIL-releasing numpy/BLAS work concurrently.
    results: dict[int, np.ndarray] = {}

    def run(i: int) -> None:
        results[i] = _thread_work(100 + i)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(4):
        out[f"pythread{i}"] = _h(results[i])
    # Separate processes (fork; uses /dev/shm semaphores).
    import multiprocessing as mp

    with mp.get_context("fork").Pool(2) as pool:
        for i, h in enumerate(pool.map(_proc_work, [200, 201, 202])):
            out[f"process{i}"] = h
    return out


def main() -> int:
    if len(sys.argv) != 3 or sys.argv[1] not in ("ref", "check"):
        print(__doc__, file=sys.stderr)
        return 2
    mode, path = sys.argv[1], sys.argv[2]
    res = compute()
    if mode == "ref":
        with open(path, "w") as f:
            json.dump(res, f, indent=1)
        return 0
    with open(path) as f:
        ref = json.load(f)
    bad = [k for k in ref if res.get(k) != ref[k]]
    try:
        feats = np._core._multiarray_umath.__cpu_features__
        avx512 = [k for k, v in feats.items() if v and k.startswith("AVX512_")]
        simd = avx512[-1] if avx512 else ("AVX2" if feats.get("AVX2") else "baseline")
    except AttributeError:
        simd = "unknown"
    if bad:
        print(f"FAIL numpy results differ from the host in: {', '.join(bad)}")
        return 1
    print(
        f"PASS numpy/OpenBLAS results bit-identical to the host ({len(ref)} checks: "
        f"4 concurrent python threads, 3 processes; numpy SIMD up to {simd})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
