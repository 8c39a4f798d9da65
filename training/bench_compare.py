"""Same-run speed ratios of sdevo's CPU network against the PyTorch reference.

    training/.venv/bin/python training/bench_compare.py [--rounds 5] [--threads 2]

Alternates, round by round, one PyTorch pass over the modules (bench_torch.py's functions, same
shapes) with one run of `cargo run --release -p pipeline --example net_timing`, and keeps the best
time of each side per module, so both sides see the same machine load (the development machine
is shared). Prints a markdown table with speed-ups and GFLOP/s.
"""
import argparse
import json
import os
import subprocess
import sys

import torch

sys.path.insert(0, os.path.dirname(__file__))
import bench_torch as bt  # noqa: E402

ROOT = os.path.join(os.path.dirname(__file__), "..")
GFLOP = {  # 2 × MAC of the direct convolution (network.md §10), also for the Winograd layers
    "fnet_640x480": 2 * 6.107136, "inet_640x480": 2 * 6.4217088, "scorer_640x480": 2 * 1.929,
    "fnet_640x480_direct": 2 * 6.107136, "inet_640x480_direct": 2 * 6.4217088,
    "update_1000_edges": None, "update_1000_edges_dense": None, "corr_1000_edges": 2 * 0.147456, "gemm_1024": 2 * 1024 ** 3 / 1e9,
}
LABELS = {
    "fnet_640x480": "fnet 640×480", "inet_640x480": "inet 640×480",
    "fnet_640x480_direct": "fnet 640×480, direct 3×3 kernel", "inet_640x480_direct": "inet 640×480, direct 3×3 kernel",
    "scorer_640x480": "scorer 640×480",
    "update_1000_edges": "update, 1,000 edges",
    "update_1000_edges_dense": "update, 1,000 edges (dense graph)", "corr_1000_edges": "correlation, 1,000 edges",
}


def torch_pass(reps):
    out = {}
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()):
        sys.argv = ["bench_torch.py", "--threads", str(torch.get_num_threads()), "--reps", str(reps),
                    "--json", os.path.join(os.environ.get("TMPDIR", "/tmp"), "sdevo_torch_pass.json")]
        bt.main()
    with open(sys.argv[-1]) as f:
        out = json.load(f)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    mode = "single" if a.threads == 1 else "all"
    subprocess.run(["cargo", "build", "--release", "-q", "-p", "pipeline", "--example", "net_timing"],
                   cwd=ROOT, check=True)
    target = os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target"))
    exe = os.path.join(target, "release", "examples", "net_timing")
    best_t, best_r, executed = {}, {}, {}
    for _ in range(a.rounds):
        t = torch_pass(1)
        env = dict(os.environ, RAYON_NUM_THREADS=str(a.threads))
        r = json.loads(subprocess.run([exe, "1", mode], capture_output=True, text=True, check=True, env=env).stdout)
        executed = r.get("executed_gmac", {})
        for k in GFLOP:
            tk = k.removesuffix("_direct")  # the direct-kernel rows against the same PyTorch module
            best_t[k] = min(best_t.get(k, 1e9), t[tk])
            best_r[k] = min(best_r.get(k, 1e9), r[k])
    # Per-edge MACs of network.md §10.2 (2.69952 M) × 1,000 edges; the per-group SoftAgg `h`
    # layers are left out, so this slightly understates the work.
    GFLOP["update_1000_edges"] = 2 * 2.69952
    GFLOP["update_1000_edges_dense"] = 2 * 2.69952
    peak_r = GFLOP["gemm_1024"] / best_r["gemm_1024"]
    peak_t = GFLOP["gemm_1024"] / best_t["gemm_1024"]
    print(f"{a.rounds} alternating rounds, {a.threads} thread(s), torch {torch.__version__}; "
          f"GEMM 1024³ f32: faer {peak_r:.0f} GFLOP/s, PyTorch {peak_t:.0f} GFLOP/s\n")
    # GFLOP/s: the direct convolution's count over the time (for Winograd layers a
    # direct-equivalent rate); "executed": the multiplies the kernels ran (Winograd tiles,
    # space-to-depth phase kernels; transforms not counted), for the default-path encoder rows.
    print("| module | sdevo (ms) | PyTorch (ms) | speed-up | sdevo GFLOP/s (direct-equivalent) "
          "| % of faer GEMM peak | executed GFLOP/s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for k, label in LABELS.items():
        gf = GFLOP[k] / best_r[k]
        ex = f"{2 * executed[k] / best_r[k]:.1f}" if k in executed else "—"
        print(f"| {label} | {best_r[k] * 1e3:.1f} | {best_t[k] * 1e3:.1f} | {best_t[k] / best_r[k]:.2f}× "
              f"| {gf:.1f} | {100 * gf / peak_r:.0f} % | {ex} |")


if __name__ == "__main__":
    main()
