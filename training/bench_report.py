"""Prints the `## network` table of BENCHMARKS.md from one run of both benchmarks.

    training/bench.sh            # runs criterion + bench_torch.py, then this script

Reads criterion's samples (target/criterion/<group>/<bench>/new/sample.json) and the PyTorch
timings (JSON from bench_torch.py). Both sides are "best of N" per-iteration times, which is the
least load-sensitive statistic on a shared machine.
"""
import json
import os
import sys

ROOT = os.path.join(os.path.dirname(__file__), "..")
CRIT = os.environ.get("CRITERION_DIR", os.path.join(ROOT, "target", "criterion"))

# (row label, criterion group/bench, torch key, GFLOP per call)
ROWS = [
    ("fnet 640×480", "net_640x480/fnet", "fnet_640x480", 2 * 6.107136),
    ("inet 640×480", "net_640x480/inet", "inet_640x480", 2 * 6.4217088),
    ("scorer 640×480", "net_640x480/scorer", "scorer_640x480", None),
    ("update, 1,000 edges", "update/1000_edges", "update_1000_edges", None),
    ("update, 1,000 edges (dense)", "update/1000_edges_dense", "update_1000_edges_dense", None),
    ("correlation, 1,000 edges", "correlation/1000_edges", "corr_1000_edges", 2 * 0.147456),
]


def best(path):
    with open(os.path.join(CRIT, path, "new", "sample.json")) as f:
        s = json.load(f)
    return min(t / i for t, i in zip(s["times"], s["iters"])) * 1e-9


def throughput(path):
    with open(os.path.join(CRIT, path, "new", "benchmark.json")) as f:
        b = json.load(f)
    t = b.get("throughput") or {}
    return t.get("Elements")


def main():
    torch = json.load(open(sys.argv[1]))
    peak_path = "gemm/1024_all"
    peak = 2 * 1024 ** 3 / best(peak_path) / 1e9
    peak1 = 2 * 1024 ** 3 / best("gemm/1024_1thread") / 1e9
    tpeak = 2 * 1024 ** 3 / torch["gemm_1024"] / 1e9
    print(f"GEMM 1024³ f32: faer {peak:.1f} GFLOP/s on all cores ({peak1:.1f} on one); "
          f"PyTorch {tpeak:.1f} GFLOP/s ({torch['threads']} threads, torch {torch['torch']})\n")
    print("| module | sdevo (ms) | PyTorch (ms) | speed-up | sdevo GFLOP/s | % of faer GEMM peak |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for label, path, key, _ in ROWS:
        t = best(path)
        flop = throughput(path)
        gf = flop / t / 1e9 if flop else float("nan")
        print(f"| {label} | {t * 1e3:.1f} | {torch[key] * 1e3:.1f} | {torch[key] / t:.2f}× | {gf:.1f} | {100 * gf / peak:.0f} % |")


if __name__ == "__main__":
    main()
