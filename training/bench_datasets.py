"""Bench of sdevo's DSEC HDF5 reader against h5py on the same file, in the same run.

    cargo build --release -p datasets --example read_rate
    training/.venv/bin/python training/bench_datasets.py TARGET_DIR/release/examples/read_rate [N_EVENTS]

Writes a DSEC-layout events.h5 (Blosc/zstd, random pixels, ~1 Mev/s Poisson times) into a
temporary folder, then reads all events three times with each reader and reports the best:
- sdevo: `H5EventReader` in 64 Ki-event hyperslabs into reused buffers, building `Event`s;
- h5py: the same 64 Ki-event slices of the four columns, with `t_offset` added (numpy), which
  is what DSEC's own `eventslicer.py` does per window.
Prints one JSON object per reader (best wall time of three passes, and CPU seconds per pass,
which a loaded machine distorts less), sdevo's peak resident memory, and the ratios.
"""
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import h5py
import hdf5plugin
import numpy as np

CHUNK = 1 << 16


def write(path, n):
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.exponential(1.0, n)).astype(np.uint32)  # ~1 event/us
    x = rng.integers(0, 640, n, dtype=np.uint16)
    y = rng.integers(0, 480, n, dtype=np.uint16)
    p = rng.integers(0, 2, n, dtype=np.uint8)
    comp = dict(hdf5plugin.Blosc(cname="zstd", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))
    with h5py.File(path, "w", libver=("earliest", "v108")) as f:
        for name, data in (("x", x), ("y", y), ("t", t), ("p", p)):
            f.create_dataset(f"events/{name}", data=data, chunks=(CHUNK,), **comp)
        ms = np.searchsorted(t, np.arange(int(t[-1]) // 1000 + 1) * 1000).astype(np.uint64)
        f.create_dataset("ms_to_idx", data=ms, **comp)
        f.create_dataset("t_offset", data=np.array([36_000_000_000], dtype=np.int64))


def h5py_read(path, repeats=3):
    best, n, checksum = float("inf"), 0, 0
    cpu0 = time.process_time()
    for _ in range(repeats):
        t0 = time.perf_counter()
        with h5py.File(path, "r") as f:
            ev = f["events"]
            dx, dy, dt, dp = ev["x"], ev["y"], ev["t"], ev["p"]
            off = int(f["t_offset"][0])
            total = dt.shape[0]
            s = 0
            count = 0
            for a in range(0, total, CHUNK):
                b = min(a + CHUNK, total)
                x, y, t, p = dx[a:b], dy[a:b], dt[a:b].astype(np.int64) + off, dp[a:b]
                count += len(t)
                s ^= int(t[-1])  # touch the data
        best = min(best, time.perf_counter() - t0)
        n, checksum = count, s
    cpu = (time.process_time() - cpu0) / repeats
    return {"events": n, "best_s": best, "events_per_s": n / best, "cpu_s_per_pass": cpu,
            "events_per_cpu_s": n / cpu, "touch": checksum}


def main():
    binary = sys.argv[1]
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 20_000_000
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "events.h5")
        write(path, n)
        size = os.path.getsize(path)
        py = h5py_read(path)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = subprocess.run([binary, path, "3"], check=True, capture_output=True, text=True).stdout
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        rs = json.loads(out)
        cpu = (after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime) / 3
        rs.update({"cpu_s_per_pass": cpu, "events_per_cpu_s": rs["events"] / cpu})
    print(json.dumps({"file_bytes": size, "events": n, "hdf5_h5py": h5py.version.hdf5_version}))
    print(json.dumps({"reader": "sdevo H5EventReader", **rs}))
    print(json.dumps({"reader": "h5py " + h5py.__version__, **py}))
    print(json.dumps({"ratio_sdevo_over_h5py_wall": rs["events_per_s"] / py["events_per_s"],
                      "ratio_sdevo_over_h5py_cpu": rs["events_per_cpu_s"] / py["events_per_cpu_s"]}))


if __name__ == "__main__":
    main()
