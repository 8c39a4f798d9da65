"""Derives the lite model size from the CPU throughput measured in BENCHMARKS.md (network section).

    python3 training/lite_size.py

Per-frame cost of the full tracker at 640x480 = left encoders (fnet + inet + scorer) + right fnet
+ update operator and correlation on every edge of the patch graph (network.md §10), with each
module's single-thread throughput taken from the measured one-thread table (sdevo column):
MACs of the module at the official size divided by its measured time. Assumes that throughput
holds at smaller widths (GEMMs narrower than 64 run less efficiently, so this is optimistic for
the lite sizes; the margin below is kept for that) and that 2 cores give 2x (the left encoders
and the right encoder + graph work run side by side). Budget: 10 Hz on 2 cores = 200 core-ms.
"""

H, W = 480, 640

# Measured, one thread (BENCHMARKS.md, network, "One thread each"), ms.
T_FNET, T_INET, T_SCORER = 128.0, 134.0, 39.6
T_UPDATE_1000, T_CORR_1000 = 49.6, 14.7


def conv_macs(cin, cout, k, h, w):
    return cin * cout * k * k * h * w


def encoder_macs(dim, out, bins=5):
    h2, w2, h4, w4 = H // 2, W // 2, H // 4, W // 4
    m = conv_macs(bins, dim, 7, h2, w2)
    m += 4 * conv_macs(dim, dim, 3, h2, w2)
    m += conv_macs(dim, 2 * dim, 3, h4, w4) + conv_macs(2 * dim, 2 * dim, 3, h4, w4)
    m += conv_macs(dim, 2 * dim, 1, h4, w4)
    m += 2 * conv_macs(2 * dim, 2 * dim, 3, h4, w4)
    m += conv_macs(2 * dim, out, 1, h4, w4)
    return m


def update_macs_per_edge(d, corr=882):
    # corr MLP (882->d, d->d, d->d), c1 + c2 (2 Linear each), SoftAgg f,g x2, gru 2x(gate+2 res), heads
    return corr * d + 2 * d * d + 4 * d * d + 4 * d * d + 6 * d * d + 4 * d


def corr_macs_per_edge(c):
    return 8 * 8 * 9 * 2 * c


SCORER_MACS = conv_macs(5, 8, 3, 478, 638) + conv_macs(8, 16, 3, 476, 636) \
    + conv_macs(16, 32, 3, 474, 634) + conv_macs(32, 1, 3, 472, 632)

# Throughputs (MAC per ms) from the official-size measurements.
ENC_RATE = (encoder_macs(32, 128) / T_FNET + encoder_macs(32, 384) / T_INET) / 2
SCORER_RATE = SCORER_MACS / T_SCORER
UPD_RATE = update_macs_per_edge(384) * 1000 / T_UPDATE_1000
CORR_RATE = corr_macs_per_edge(128) * 1000 / T_CORR_1000


def edges(M, r, rw):
    """Upper bound of temporal edges at update time (network.md §10.3)."""
    return M * sum(r + min(a, r - 1) for a in range(rw + 1))


def frame_ms(dim, f, d, E):
    enc = (2 * encoder_macs(dim, f) + encoder_macs(dim, d)) / ENC_RATE + SCORER_MACS / SCORER_RATE
    graph = E * (update_macs_per_edge(d) / UPD_RATE + corr_macs_per_edge(f) / CORR_RATE)
    return enc, graph


def main():
    print(f"rates (GMAC/s, one thread): encoders {ENC_RATE / 1e6:.1f}, scorer {SCORER_RATE / 1e6:.1f}, "
          f"update {UPD_RATE / 1e6:.1f}, correlation {CORR_RATE / 1e6:.1f}")
    graphs = [("DSEC graph M=96 r=RW=10", edges(96, 10, 10)), ("M=64 r=RW=8", edges(64, 8, 8)),
              ("M=48 r=RW=8", edges(48, 8, 8))]
    sizes = [("official 32/128/384", 32, 128, 384), ("16/64/128", 16, 64, 128), ("16/32/96", 16, 32, 96),
             ("lite 16/32/64", 16, 32, 64), ("16/32/48", 16, 32, 48)]
    print(f"{'size dim/fnet/inet':22s} {'encoders':>9s} " + " ".join(f"{g:>26s}" for g, _ in graphs))
    print(f"{'':22s} {'':>9s} " + " ".join(f"{f'E={e}':>26s}" for _, e in graphs))
    for name, dim, f, d in sizes:
        cols = []
        for _, E in graphs:
            enc, gr = frame_ms(dim, f, d, E)
            tot = enc + gr
            cols.append(f"{gr:7.0f} + enc = {tot:5.0f} ({tot / 2:4.0f})")
        enc, _ = frame_ms(dim, f, d, 0)
        print(f"{name:22s} {enc:7.0f}ms " + " ".join(f"{c:>26s}" for c in cols))
    print("core-ms per frame: graph work + encoders = total (wall ms on 2 cores); 10 Hz needs <= 100")


if __name__ == "__main__":
    main()
