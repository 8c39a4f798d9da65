"""Writes the dataset-layout fixtures under tests/data/datasets/ (see the README there).

    training/.venv/bin/pip install h5py hdf5plugin
    training/.venv/bin/python training/make_dataset_fixtures.py

Each fixture is a tiny sequence folder in one dataset's exact on-disk layout
(shared/spec/datasets.md 2.2, 3): a few thousand events per camera, the index datasets, the
filters the real files use, and a short ground-truth file in the native format. Event values
follow a closed formula (`events()` below) that the Rust tests recompute, so reading back is
checked exactly. Deterministic: rerunning writes the same data.
"""
import os
import shutil

import h5py
import hdf5plugin
import numpy as np

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "data", "datasets")
N = 3000  # events per camera
# Files readable by HDF5 1.8 and later (Debian's libhdf5 is 1.10).
LIBVER = ("earliest", "v108")


def events(cam, n, w, h):
    """Event i of camera `cam` (0 left, 1 right): relative time in us, x, y, polarity.

    The Rust tests use the same formula (tests/datasets.rs, `expected`)."""
    i = np.arange(n, dtype=np.int64)
    t = i * 97 + (i * i) % 13 + 3 * cam  # strictly increasing, ~0.29 s
    x = (i * 7919 + cam * 101) % w
    y = (i * 104729 + cam * 7) % h
    p = ((i * 31) >> 3) & 1
    return t, x.astype(np.uint16), y.astype(np.uint16), p


def ms_to_idx(t_rel):
    """Entry ms = first index with t >= ms * 1000 (DSEC's definition)."""
    n_ms = int(t_rel[-1] // 1000) + 1
    return np.searchsorted(t_rel, np.arange(n_ms, dtype=np.int64) * 1000, side="left").astype(np.uint64)


def write_dsec_like(path, cam, w, h, t_dtype, p_dtype, t_offset, comp, chunk=1024, top_level=False):
    """DSEC layout: events/{x,y,t,p}, ms_to_idx, optional t_offset (datasets.md 2.2)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    t, x, y, p = events(cam, N, w, h)
    with h5py.File(path, "w", libver=LIBVER) as f:
        g = f if top_level else f.create_group("events")
        for name, data in (("x", x), ("y", y), ("t", t.astype(t_dtype)), ("p", p.astype(p_dtype))):
            g.create_dataset(name, data=data, chunks=(chunk,), **comp)
        f.create_dataset("ms_to_idx", data=ms_to_idx(t), chunks=(256,), **comp)
        if t_offset is not None:
            f.create_dataset("t_offset", data=np.array([t_offset], dtype=np.int64))


def write_rectify_map(path):
    """DSEC rectify_map.h5: float32 (480, 640, 2), stored only as a fill value (the tests check
    its presence and shape; the values are not used by the reader)."""
    with h5py.File(path, "w", libver=LIBVER) as f:
        f.create_dataset("rectify_map", shape=(480, 640, 2), dtype=np.float32, chunks=(60, 80, 2),
                         fillvalue=0.0, compression="gzip")


def write_tum(path, t0, n, dt, header_lines=(), t_scale=1.0):
    """A short trajectory: moves along +z with a slow yaw; TUM columns."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        for hl in header_lines:
            f.write(hl + "\n")
        for k in range(n):
            a = 0.01 * k
            t = (t0 + k * dt) * t_scale
            ts = f"{int(round(t))}" if t_scale != 1.0 else f"{t:.6f}"
            f.write(f"{ts} {0.1 * k:.6f} {0.02 * k:.6f} {0.5 * k:.6f} 0.0 {np.sin(a / 2):.9f} 0.0 {np.cos(a / 2):.9f}\n")


def poses(n):
    """n homogeneous 4x4 poses (yaw a_k about y, translation (0.1k, 0.02k, 0.5k))."""
    out = np.zeros((n, 4, 4))
    for k in range(n):
        a = 0.01 * k
        c, s = np.cos(a), np.sin(a)
        out[k] = [[c, 0, s, 0.1 * k], [0, 1, 0, 0.02 * k], [-s, 0, c, 0.5 * k], [0, 0, 0, 1]]
    return out


def main():
    if os.path.isdir(OUT):
        for name in os.listdir(OUT):
            if name != "README.md":
                shutil.rmtree(os.path.join(OUT, name))
    os.makedirs(OUT, exist_ok=True)
    blosc_zstd = dict(hdf5plugin.Blosc(cname="zstd", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))
    dsec_offset = 36_000_123_456  # DSEC clock, us (SDEVO's DSEC GT times are ~36,000 s)

    # DSEC: events/{left,right}/events.h5 + rectify_map.h5, Blosc/zstd, u32 t, u8 p.
    seq = os.path.join(OUT, "dsec", "zurich_city_04_a")
    for cam, side in enumerate(("left", "right")):
        d = os.path.join(seq, "events", side)
        write_dsec_like(os.path.join(d, "events.h5"), cam, 640, 480, np.uint32, np.uint8, dsec_offset, blosc_zstd)
        write_rectify_map(os.path.join(d, "rectify_map.h5"))
    # SDEVO's 04a GT convention (x left, y up, z forward), on the DSEC clock.
    write_tum(os.path.join(seq, "04a.txt"), dsec_offset * 1e-6, 5, 0.2)

    # TUM-VIE: *events_left.h5 / *events_right.h5, no t_offset, 1280x720, gzip; mocap_data.txt.
    seq = os.path.join(OUT, "tumvie", "mocap-desk2")
    for cam, side in enumerate(("left", "right")):
        write_dsec_like(os.path.join(seq, f"mocap-desk2-events_{side}.h5"), cam, 1280, 720, np.int64, np.uint8,
                        None, dict(compression="gzip", compression_opts=4))
    write_tum(os.path.join(seq, "mocap_data.txt"), 1000.0, 20, 8333.0, header_lines=["# timestamp[us] tx ty tz qx qy qz qw"], t_scale=1.0)

    # VECtor: *.synced.{left,right}_event.hdf5, DSEC layout, plain Zstandard (32015), t_offset = UNIX us.
    seq = os.path.join(OUT, "vector", "corner_slow")
    vec_offset = 1_643_091_527_000_000
    for cam, side in enumerate(("left", "right")):
        write_dsec_like(os.path.join(seq, f"corner_slow1.synced.{side}_event.hdf5"), cam, 640, 480, np.uint32,
                        np.uint8, vec_offset, dict(hdf5plugin.Zstd(clevel=3)))
    write_tum(os.path.join(seq, "corner_slow1.synced.gt.txt"), vec_offset * 1e-6, 12, 1 / 120,
              header_lines=["#timestamp tx ty tz qx qy qz qw", "#[s] [m] [m] [m] [] [] [] []"])

    # MVSEC: <seq>_data.hdf5 with davis/{left,right}/events (N,4) float64 [x, y, t s, p +-1]; <seq>_gt.hdf5.
    seq = os.path.join(OUT, "mvsec", "indoor_flying1")
    os.makedirs(seq, exist_ok=True)
    mv_t0 = 1_504_645_177.0  # UNIX s
    with h5py.File(os.path.join(seq, "indoor_flying1_data.hdf5"), "w", libver=LIBVER) as f:
        for cam, side in enumerate(("left", "right")):
            t, x, y, p = events(cam, N, 346, 260)
            rows = np.stack([x.astype(np.float64), y.astype(np.float64), mv_t0 + t * 1e-6, 2.0 * p - 1.0], axis=1)
            f.create_dataset(f"davis/{side}/events", data=rows, chunks=(512, 4), compression="gzip")
    with h5py.File(os.path.join(seq, "indoor_flying1_gt.hdf5"), "w", libver=LIBVER) as f:
        f.create_dataset("davis/left/pose", data=poses(10))
        f.create_dataset("davis/left/pose_ts", data=mv_t0 + np.arange(10) * 0.011)

    # M3ED: one <seq>_data.h5 with prophesee/{left,right}/{x,y,t,p,ms_map_idx}, LZF; <seq>_pose_gt.h5.
    seq = os.path.join(OUT, "m3ed", "car_urban_day_horse")
    os.makedirs(seq, exist_ok=True)
    with h5py.File(os.path.join(seq, "car_urban_day_horse_data.h5"), "w", libver=LIBVER) as f:
        for cam, side in enumerate(("left", "right")):
            t, x, y, p = events(cam, N, 1280, 720)
            g = f.create_group(f"prophesee/{side}")
            for name, data in (("x", x), ("y", y), ("t", t.astype(np.int64)), ("p", p.astype(np.int8))):
                g.create_dataset(name, data=data, chunks=(1000,), compression="lzf")
            g.create_dataset("ms_map_idx", data=ms_to_idx(t), compression="lzf")
    with h5py.File(os.path.join(seq, "car_urban_day_horse_pose_gt.h5"), "w", libver=LIBVER) as f:
        inv = np.linalg.inv(poses(8))  # the file stores Cn_T_C0, the inverse of the pose
        f.create_dataset("Cn_T_C0", data=inv)
        f.create_dataset("ts", data=(np.arange(8) * 100_000).astype(np.int64))

    # Bad input 1: DSEC layout compressed with a filter sdevo does not decode (LZ4, id 32004).
    seq = os.path.join(OUT, "bad", "needs_lz4", "zurich_city_09_a")
    for cam, side in enumerate(("left", "right")):
        d = os.path.join(seq, "events", side)
        write_dsec_like(os.path.join(d, "events.h5"), cam, 640, 480, np.uint32, np.uint8, 0, dict(hdf5plugin.LZ4()))
        write_rectify_map(os.path.join(d, "rectify_map.h5"))
    # Bad input 2: timestamps go backwards at event 2000 of the left camera.
    seq = os.path.join(OUT, "bad", "backwards", "zurich_city_11_a")
    for cam, side in enumerate(("left", "right")):
        d = os.path.join(seq, "events", side)
        path = os.path.join(d, "events.h5")
        write_dsec_like(path, cam, 640, 480, np.uint32, np.uint8, 0, {})
        if cam == 0:
            with h5py.File(path, "r+") as f:
                f["events/t"][2000] = 1000  # earlier than event 1999 (~194 ms)
        write_rectify_map(os.path.join(d, "rectify_map.h5"))


if __name__ == "__main__":
    main()
