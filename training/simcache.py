"""Reader of the training cache written by `sdevo simulate --training-cache DIR` (numpy only).

Format (training/README.md): one folder `clip_NNNNNN/` per clip with `header.json` and raw
little-endian arrays named in `header["arrays"]` (file, numpy dtype string, shape). Folders still
being written end in `.partial` and are skipped.
"""
import json
import os

import numpy as np

FORMAT = "sdevo-training-cache"
VERSION = 1


def list_clips(root):
    """Complete clip folders under `root`, sorted."""
    if not os.path.isdir(root):
        return []
    return sorted(os.path.join(root, d) for d in os.listdir(root)
                  if d.startswith("clip_") and not d.endswith(".partial")
                  and os.path.isfile(os.path.join(root, d, "header.json")))


class Clip:
    """One clip: `header` (dict) and memory-mapped arrays by name (`voxels_left`, `voxels_right`
    when present, `depth`)."""

    def __init__(self, path):
        self.path = path
        with open(os.path.join(path, "header.json")) as f:
            self.header = json.load(f)
        h = self.header
        if h.get("format") != FORMAT or h.get("version") != VERSION:
            raise ValueError(f"{path}: not a {FORMAT} v{VERSION} clip "
                             f"(format {h.get('format')!r}, version {h.get('version')!r})")
        self.arrays = {}
        for name, a in h["arrays"].items():
            fn = os.path.join(path, a["file"])
            shape = tuple(a["shape"])
            need = int(np.prod(shape)) * np.dtype(a["dtype"]).itemsize
            got = os.path.getsize(fn)
            if got != need:
                raise ValueError(f"{fn}: {got} bytes, header says {need} ({a['dtype']} {shape})")
            self.arrays[name] = np.memmap(fn, dtype=np.dtype(a["dtype"]), mode="r", shape=shape)
        self.frames = h["frames"]
        self.width, self.height = h["width"], h["height"]
        self.intrinsics = np.array(h["intrinsics"], dtype=np.float64)  # fx fy cx cy, full res
        self.poses = np.array(h["world_from_rect_left"], dtype=np.float64)  # [F, 7]
        self.times_us = np.array(h["frame_time_us"], dtype=np.int64)
        self.baseline_m = h["baseline_m"]

    def voxels(self, camera="left"):
        return self.arrays[f"voxels_{camera}"]

    def depth(self):
        return self.arrays["depth"]


def quat_to_matrix(q):
    """[..., 4] (x, y, z, w) -> [..., 3, 3]."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def cam_from_world(poses):
    """world_from_cam rows (tx ty tz qx qy qz qw) -> (R [F,3,3], t [F,3]) of cam_from_world."""
    R_wc = quat_to_matrix(poses[:, 3:7])
    t_wc = poses[:, :3]
    R = np.swapaxes(R_wc, -1, -2)
    t = -np.einsum("fij,fj->fi", R, t_wc)
    return R, t


if __name__ == "__main__":
    import sys
    for p in list_clips(sys.argv[1] if len(sys.argv) > 1 else "training/cache"):
        c = Clip(p)
        s = c.header["sim"]
        v = np.asarray(c.voxels("left"), dtype=np.float32)
        d = np.asarray(c.depth())
        print(f"{os.path.basename(p)}: {s['scene']:6s} {s['camera']:8s} {s['trajectory']:8s} "
              f"{c.frames} frames {c.width}x{c.height}, nonzero {np.mean(v != 0):.3f}, "
              f"depth {np.median(d[d > 0]):.2f} m median, sky {np.mean(d == 0):.2f}")
