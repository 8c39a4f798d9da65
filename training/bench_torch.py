"""PyTorch CPU timings of the reference modules at the sizes of pipeline/benches/net.rs.

    training/.venv/bin/python training/bench_torch.py [--threads 2] [--json out.json]

Times fnet, inet and the scorer on a 640x480 voxel grid, the update operator on 1,000 edges and a
vectorised correlation on 1,000 edges (official sizes, random weights), as the median of a few
runs after a warm-up. The update operator here uses torch_scatter-free grouped ops (index_add)
so it is representative of DEVO's own vectorised implementation, not of the slow per-group loop
in devo_ref (which is written for clarity, not speed).
"""
import argparse
import json
import os
import sys
import time

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(__file__))
from devo_ref.model import EVONet, neighbors  # noqa: E402


def timeit(fn, reps):
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    ts.sort()
    return ts[len(ts) // 2]


def scatter_softmax_sum(agg, x, gid, ng):
    a = agg.g(x)
    fx = agg.f(x)
    d = x.shape[1]
    mx = torch.full((ng, d), -float("inf")).scatter_reduce(0, gid[:, None].expand(-1, d), a, "amax")
    ea = torch.exp(a - mx[gid])
    den = torch.zeros(ng, d).index_add_(0, gid, ea)
    y = torch.zeros(ng, d).index_add_(0, gid, ea / den[gid] * fx)
    return agg.h(y)[gid]


def update_vectorised(u, net, inp, corr, ii, jj, kk, ix, jx, gk, nk, gij, nij):
    net = net + inp + u.corr(corr)
    net = u.norm(net)
    mix = (ix >= 0).float()[:, None]
    mjx = (jx >= 0).float()[:, None]
    net = net + u.c1(mix * net[ix.clamp(min=0)])
    net = net + u.c2(mjx * net[jx.clamp(min=0)])
    net = net + scatter_softmax_sum(u.agg_kk, net, gk, nk)
    net = net + scatter_softmax_sum(u.agg_ij, net, gij, nij)
    net = u.gru(net)
    return net, u.d(net), u.w(net)


def corr_vectorised(gmap, pyr1, pyr2, kk, jj, coords, R=3):
    """[E,882] like altcorr.corr: gather 8x8 integer taps, dot, bilinear blend (no python loops)."""
    E = kk.shape[0]
    outs = []
    for F_, s in ((pyr1, 1.0), (pyr2, 4.0)):
        n, C, h, w = F_.shape
        x = coords[:, 0] / s  # [E,3,3]
        y = coords[:, 1] / s
        x0, y0 = torch.floor(x), torch.floor(y)
        fx, fy = x - x0, y - y0
        off = torch.arange(-R, R + 2)
        xs = x0.long()[..., None] + off  # [E,3,3,8]
        ys = y0.long()[..., None] + off
        valid = ((xs >= 0) & (xs < w))[..., None, :] & ((ys >= 0) & (ys < h))[..., :, None]  # [E,3,3,8y,8x]
        xi = xs.clamp(0, w - 1)[..., None, :].expand(-1, -1, -1, 8, 8)
        yi = ys.clamp(0, h - 1)[..., :, None].expand(-1, -1, -1, 8, 8)
        Fh = F_.permute(0, 2, 3, 1)  # [n,h,w,C]
        taps = Fh[jj[:, None, None, None, None], yi, xi]  # [E,3,3,8,8,C]
        g = gmap[kk].permute(0, 2, 3, 1)  # [E,3,3,C]
        d = (taps * g[:, :, :, None, None, :]).sum(-1) * valid  # [E,3,3,8,8]
        fx, fy = fx[..., None, None], fy[..., None, None]
        v = ((1 - fy) * (1 - fx) * d[..., :-1, :-1] + (1 - fy) * fx * d[..., :-1, 1:]
             + fy * (1 - fx) * d[..., 1:, :-1] + fy * fx * d[..., 1:, 1:])  # [E,3,3,7y,7x]
        outs.append(v.permute(0, 4, 3, 1, 2))  # [E,7x,7y,3,3]
    return torch.stack(outs, -1).reshape(E, -1)


def graph(e):
    ii, jj, kk = [], [], []
    for t in range(10):
        for p in range(96):
            for i in range(10):
                if len(ii) == e:
                    return torch.tensor(ii), torch.tensor(jj), torch.tensor(kk)
                ii.append(i)
                jj.append(t)
                kk.append(i * 96 + p)
    return torch.tensor(ii), torch.tensor(jj), torch.tensor(kk)


def graph_dense(e):
    """100 patches (10 source frames x 10) each seen in all 10 target frames (e = 1,000)."""
    p = torch.arange(e) // 10
    return p // 10, torch.arange(e) % 10, p


def check():
    """The vectorised versions timed here agree with devo_ref's plain ones."""
    from devo_ref.model import correlation, group_ids
    torch.manual_seed(1)
    m = EVONet(dim=8, dim_fnet=16, dim_inet=32).eval()
    E = 40
    ii, jj, kk = graph(E)
    jj = jj % 2
    kk = kk % 20
    fm = torch.randn(2, 16, 20, 24)
    gmap = torch.randn(20, 16, 3, 3)
    c = torch.rand(E, 2, 3, 3) * 30 - 3
    ref = correlation(gmap, list(fm), kk.tolist(), jj.tolist(), c)
    got = corr_vectorised(gmap, fm, F.avg_pool2d(fm, 4, 4), kk, jj, c)
    assert torch.allclose(ref, got, atol=1e-4), float((ref - got).abs().max())
    net, inp, corr = torch.randn(E, 32), torch.randn(E, 32), torch.randn(E, 882)
    ix, jx = neighbors(kk, jj)
    _, gk = torch.unique(kk, return_inverse=True)
    _, gij = torch.unique(ii * 12345 + jj, return_inverse=True)
    with torch.no_grad():
        a = m.update(net, inp, corr, ii, jj, kk)
        b = update_vectorised(m.update, net, inp, corr, ii, jj, kk, ix, jx, gk, int(gk.max()) + 1, gij, int(gij.max()) + 1)
    for x, y in zip(a, b):
        assert torch.allclose(x, y, atol=1e-5), float((x - y).abs().max())
    print("vectorised corr and update agree with devo_ref")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--check", action="store_true", help="only check the vectorised ops")
    a = ap.parse_args()
    if a.check:
        return check()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    m = EVONet().eval()
    res = {"threads": a.threads, "torch": torch.__version__}
    with torch.no_grad():
        v = torch.randn(1, 5, 480, 640) * (torch.rand(1, 5, 480, 640) < 0.2)
        res["fnet_640x480"] = timeit(lambda: m.patchify.fnet(v) / 4.0, a.reps)
        res["inet_640x480"] = timeit(lambda: m.patchify.inet(v) / 4.0, a.reps)
        res["scorer_640x480"] = timeit(lambda: torch.sigmoid(m.patchify.scorer(v)), a.reps)
        E = 1000
        ii, jj, kk = graph(E)
        ix, jx = neighbors(kk, jj)
        _, gk = torch.unique(kk, return_inverse=True)
        _, gij = torch.unique(ii * 12345 + jj, return_inverse=True)
        nk, nij = int(gk.max()) + 1, int(gij.max()) + 1
        net, inp, corr = torch.randn(E, 384), torch.randn(E, 384), torch.randn(E, 882)
        res["update_1000_edges"] = timeit(
            lambda: update_vectorised(m.update, net, inp, corr, ii, jj, kk, ix, jx, gk, nk, gij, nij), a.reps)
        di, dj, dk = graph_dense(E)
        dix, djx = neighbors(dk, dj)
        _, dgk = torch.unique(dk, return_inverse=True)
        _, dgij = torch.unique(di * 12345 + dj, return_inverse=True)
        dnk, dnij = int(dgk.max()) + 1, int(dgij.max()) + 1
        res["update_1000_edges_dense"] = timeit(
            lambda: update_vectorised(m.update, net, inp, corr, di, dj, dk, dix, djx, dgk, dnk, dgij, dnij), a.reps)
        fm = torch.randn(10, 128, 120, 160)
        p2 = F.avg_pool2d(fm, 4, 4)
        gmap = torch.randn(960, 128, 3, 3)
        c = torch.zeros(E, 2, 3, 3)
        c[:, 0] = torch.rand(E)[:, None, None] * 150 + 5 + (torch.arange(3.0) - 1)[None, None, :]
        c[:, 1] = torch.rand(E)[:, None, None] * 110 + 5 + (torch.arange(3.0) - 1)[None, :, None]
        res["corr_1000_edges"] = timeit(lambda: corr_vectorised(gmap, fm, p2, kk, jj, c), a.reps)
        n = 1024
        A, B = torch.randn(n, n), torch.randn(n, n)
        res["gemm_1024"] = timeit(lambda: A @ B, 10)
    for k, t in res.items():
        if isinstance(t, float):
            print(f"{k:20s} {t * 1e3:9.2f} ms")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
