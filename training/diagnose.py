"""Where a trained front end fails: the network's outputs against the simulator's ground truth on
held-out clips (a cache written with a seed far from training's), one module at a time, with the
tracker's inference semantics (exact correlation, zero hidden state, no BA):

* **flow** (what the motion probe and every update start from): on frame pairs 100 ms apart
  (the tracker's cadence), the first update's displacement `delta` for patches of the earlier
  frame at their own position (identity pose, as the probe sees them) against the GT
  displacement; distribution of the error beside the error of predicting zero;
* **motion probe**: per pair, the median |delta| the probe thresholds (2.0 px) against the
  median GT displacement;
* **stereo** (static stereo association, tracker.md §8.1): per patch, the argmax over
  disparities 0…SEARCH_RANGE/4 (¼ px steps) of `<g_left centre, F_right(x − d, y)>` against the
  GT disparity `fx·B / (4 Z)` (¼-res px);
* **scorer**: whether high-score patches have smaller flow errors (rank correlation, and the
  error of the top vs the bottom quarter by score).

    training/.venv/bin/python training/diagnose.py --weights W.safetensors --cache training/cache_heldout

Held-out cache: `sdevo simulate --training-cache training/cache_heldout --clips 6 --seed 9 --duration 3`
(both cameras; seed 9 → clip seeds 9 000 000 + i, never used by the training cache's seed 1).
"""
import argparse
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from devo_ref.model import EVONet  # noqa: E402
import simcache  # noqa: E402
from train import SIZES, corr_setup, correlation, reproject, update_op  # noqa: E402

M = 80  # patches per frame, the tracker's default


def load(weights):
    from safetensors.torch import load_file
    sd = load_file(weights)
    for name, size in SIZES.items():
        m = EVONet(bins=5, **size)
        shapes = {k: v.shape for k, v in m.state_dict().items()}
        if all(k in sd and sd[k].shape == s for k, s in shapes.items()):
            m.load_state_dict(sd)
            return m.eval(), name
    raise SystemExit(f"{weights}: matches no model size of train.SIZES")


def bilinear(fmap, x, y):
    """fmap [C,h,w], x/y [P] (¼-res px) → [P,C], zero outside."""
    C, h, w = fmap.shape
    gx = (x + 0.5) / w * 2 - 1
    gy = (y + 0.5) / h * 2 - 1
    g = torch.stack([gx, gy], -1)[None, :, None, :]
    return F.grid_sample(fmap[None], g, mode="bilinear", padding_mode="zeros", align_corners=False)[0, :, :, 0].t()


ITERS = 1


@torch.no_grad()
def run(model, clip, search_range, rng):
    H, W = clip.height // 16 * 16, clip.width // 16 * 16
    vl = clip.voxels("left")
    vr = clip.voxels("right") if "voxels_right" in clip.arrays else None
    dep = clip.depth()
    R_all, t_all = simcache.cam_from_world(clip.poses)
    fx, fy, cx, cy = clip.intrinsics
    K4 = (fx / 4, fy / 4, cx / 4, cy / 4)
    bf4 = clip.baseline_m * fx / 4
    out = {"err": [], "zero": [], "pred": [], "need": [], "probe": [], "stereo": [], "score_rank": [], "score_q": []}
    pf = model.patchify
    for a in range(0, clip.frames - 2, 2):
        b = a + 2
        ev = clip.header["cameras"]["left"]["events"]
        if min(ev[a], ev[b]) < 0.01 * clip.width * clip.height:
            continue
        va = torch.from_numpy(np.asarray(vl[a, :, :H, :W], dtype=np.float32))[None]
        vb = torch.from_numpy(np.asarray(vl[b, :, :H, :W], dtype=np.float32))[None]
        fa, fb = pf.fnet(va) / 4.0, pf.fnet(vb) / 4.0
        ia = pf.inet(va) / 4.0
        sc = torch.sigmoid(pf.scorer(va))[0, 0]
        hs, ws = sc.shape
        xs = torch.from_numpy(rng.integers(0, ws, 3 * M))
        ys = torch.from_numpy(rng.integers(0, hs, 3 * M))
        s = sc[ys, xs]
        top = s.topk(M).indices
        px, py, ps = xs[top] + 1, ys[top] + 1, s[top]
        d = torch.from_numpy(np.asarray(dep[a], dtype=np.float32))[py, px]
        ok = d > 0.2
        if ok.sum() < 8:
            continue
        px, py, ps, d = px[ok], py[ok], ps[ok], d[ok]
        P = len(px)
        off = torch.arange(-1, 2)
        gy, gx = py[:, None] + off, px[:, None] + off
        gmap = fa[0][:, gy[:, :, None], gx[:, None, :]].permute(1, 0, 2, 3)  # [P,C,3,3]
        patches = torch.stack([gx[:, None, :].expand(-1, 3, 3).float(), gy[:, :, None].expand(-1, 3, 3).float(),
                               (1.0 / d)[:, None, None].expand(-1, 3, 3)], 1)
        # GT displacement a -> b (poses relative to a).
        Ra, ta = R_all[a], t_all[a]
        Rb, tb = R_all[b] @ Ra.T, t_all[b] - R_all[b] @ Ra.T @ ta
        Rs = torch.tensor(np.stack([np.eye(3), Rb]), dtype=torch.float32)
        ts = torch.tensor(np.stack([np.zeros(3), tb]), dtype=torch.float32)
        ii = torch.zeros(P, dtype=torch.long)
        jj = torch.ones(P, dtype=torch.long)
        kk = torch.arange(P)
        gt, _ = reproject(Rs, ts, patches, K4, ii, jj, kk)
        coords = patches[:, :2]  # identity pose: each patch at its own position
        need = gt[:, :, 1, 1] - coords[:, :, 1, 1]
        fm = torch.cat([fa, fb], 0)
        corr = correlation(gmap, [corr_setup(fm), corr_setup(F.avg_pool2d(fm, 4, 4))], kk, jj, coords)
        net = torch.zeros(P, ia.shape[1])
        inp = ia[0][:, py, px].t()
        net, delta, _ = update_op(model.update, net, inp, corr, ii, jj, kk)
        # Further recurrent steps from the moved coordinates (the tracker revisits each edge on
        # the frames that follow): the gain of the accumulated answer after each.
        acc = delta.clone()
        for it in range(1, ITERS):
            moved = coords + acc[:, :, None, None]
            corr_k = correlation(gmap, [corr_setup(fm), corr_setup(F.avg_pool2d(fm, 4, 4))], kk, jj, moved)
            net, dk, _ = update_op(model.update, net, inp, corr_k, ii, jj, kk)
            acc = acc + dk
            out.setdefault(f"acc{it}", []).extend(acc.tolist())
        err = (delta - need).norm(dim=1)
        out["err"] += err.tolist()
        out["zero"] += need.norm(dim=1).tolist()
        out["pred"] += delta.tolist()
        out["need"] += need.tolist()
        out["probe"].append((float(delta.norm(dim=1).median()), float(need.norm(dim=1).median())))
        e = err.numpy()
        rs = np.argsort(np.argsort(ps.numpy()))
        re = np.argsort(np.argsort(e))
        out["score_rank"].append(float(np.corrcoef(rs, re)[0, 1]))
        q = max(1, P // 4)
        order = np.argsort(-ps.numpy())
        out["score_q"].append((float(np.median(e[order[:q]])), float(np.median(e[order[-q:]]))))
        if vr is not None:
            vra = torch.from_numpy(np.asarray(vr[a, :, :H, :W], dtype=np.float32))[None]
            fr = pf.fnet(vra)[0] / 4.0
            g = gmap[:, :, 1, 1]  # [P,C]
            best = []
            for p_ in range(P):
                cand = torch.arange(search_range, dtype=torch.float32) * 0.25
                f = bilinear(fr, px[p_].float() - cand, py[p_].float().expand(search_range))
                best.append(float(cand[int(torch.argmax(f @ g[p_]))]))
            disp_gt = bf4 / d
            out["stereo"] += (torch.tensor(best) - disp_gt).abs().tolist()
    return out


def pct(v, q):
    return float(np.percentile(v, q)) if len(v) else float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", required=True)
    ap.add_argument("--cache", default="training/cache_heldout")
    ap.add_argument("--search-range", type=int, default=180, help="SEARCH_RANGE (full-res px)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=1, help="update steps per patch (gain after each)")
    a = ap.parse_args()
    global ITERS
    ITERS = a.iters
    torch.set_num_threads(a.threads)
    model, size = load(a.weights)
    rng = np.random.default_rng(a.seed)
    tot = {}
    clips = simcache.list_clips(a.cache)
    if not clips:
        raise SystemExit(f"no clips in {a.cache}")
    for p in clips:
        c = simcache.Clip(p)
        r = run(model, c, a.search_range, rng)
        for k, v in r.items():
            tot.setdefault(k, []).extend(v)
        print(f"{os.path.basename(p)}: {c.header['sim']['scene']} {c.header['sim']['trajectory']} "
              f"{c.header['sim']['camera']}: {len(r['probe'])} pairs", file=sys.stderr)
    err, zero = np.array(tot["err"]), np.array(tot["zero"])
    probe = np.array(tot["probe"])
    print(f"weights {a.weights} ({size}); {len(clips)} held-out clips of {a.cache}; "
          f"{len(probe)} frame pairs 100 ms apart, {len(err)} patches")
    print()
    print("| quantity | p25 | median | p75 | p90 |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, v in [("GT displacement over 100 ms = error of predicting zero (¼-res px)", zero),
                    ("first-update displacement error |delta − GT| (¼-res px)", err)]:
        print(f"| {name} | {pct(v, 25):.2f} | {pct(v, 50):.2f} | {pct(v, 75):.2f} | {pct(v, 90):.2f} |")
    if tot["stereo"]:
        v = np.array(tot["stereo"])
        print(f"| stereo disparity error, block matching (¼-res px) | {pct(v, 25):.2f} | {pct(v, 50):.2f} | "
              f"{pct(v, 75):.2f} | {pct(v, 90):.2f} |")
    big = zero > 2.0
    if big.any():
        print(f"| same, patches whose GT displacement exceeds 2 px ({big.mean() * 100:.0f} %) | "
              f"{pct(err[big], 25):.2f} | {pct(err[big], 50):.2f} | {pct(err[big], 75):.2f} | {pct(err[big], 90):.2f} |")
        print(f"| GT displacement of those patches | {pct(zero[big], 25):.2f} | {pct(zero[big], 50):.2f} | "
              f"{pct(zero[big], 75):.2f} | {pct(zero[big], 90):.2f} |")
    print()
    # The terms of tests/tracker_oracle.rs's tolerance study: the answer is modelled as
    # need·(1 − bias) + noise, with outliers (error beyond 4 σ of the rest).
    pred, need = np.array(tot["pred"]), np.array(tot["need"])
    if len(need):
        gain = float((pred * need).sum() / max((need * need).sum(), 1e-12))
        resid = pred - gain * need
        rn = np.linalg.norm(resid, axis=1)
        sigma = float(1.4826 * np.median(np.abs(resid - np.median(resid, 0)))) if len(resid) else float("nan")
        out_frac = float(np.mean(rn > 4 * sigma * np.sqrt(2))) * 100
        for lo, hi in [(0.0, 1.0), (1.0, 2.0), (2.0, 1e9)]:
            sel = (zero >= lo) & (zero < hi)
            if sel.any():
                g = float((pred[sel] * need[sel]).sum() / max((need[sel] * need[sel]).sum(), 1e-12))
                print(f"first-update gain on patches with GT displacement in [{lo:g}, {hi:g}) px: {g:.2f} "
                      f"({sel.mean() * 100:.0f} % of patches)")
        for it in range(1, a.iters):
            acc = np.array(tot[f"acc{it}"])
            gk = [float((acc[sel] * need[sel]).sum() / max((need[sel] * need[sel]).sum(), 1e-12))
                  for sel in [(zero < 1), (zero >= 1) & (zero < 2), zero >= 2]]
            ek = np.linalg.norm(acc - need, axis=1)
            print(f"after {it + 1} update steps: gain {gk[0]:.2f} / {gk[1]:.2f} / {gk[2]:.2f} on [0, 1) / [1, 2) / "
                  f"[2, inf) px; error median {np.median(ek):.2f}, p90 {np.percentile(ek, 90):.2f} px")
        print(f"first-update gain (least squares of predicted on GT displacement): {gain:.2f} = zero-flow bias "
              f"{1 - gain:.2f}; residual noise sigma (MAD, per axis) {sigma:.2f} px; outliers beyond 4 sigma "
              f"{out_frac:.0f} %")
    better = float(np.mean(err < zero)) * 100
    print(f"patches whose first-update error is below the zero prediction's: {better:.0f} %")
    if len(probe):
        passes = probe[:, 0] > 2.0
        should = probe[:, 1] > 2.0
        print(f"motion probe (median |delta| > 2 px): passes on {passes.mean() * 100:.0f} % of pairs; the GT "
              f"median displacement exceeds 2 px on {should.mean() * 100:.0f} %; median of predicted / GT medians "
              f"{np.median(probe[:, 0]):.2f} / {np.median(probe[:, 1]):.2f} px")
    if tot["score_rank"]:
        q = np.array(tot["score_q"])
        print(f"scorer: rank correlation of score with flow error {np.nanmean(tot['score_rank']):+.2f} "
              f"(negative = high score, low error); median error top-quarter score {np.median(q[:, 0]):.2f} vs "
              f"bottom quarter {np.median(q[:, 1]):.2f} px")
    if tot["stereo"]:
        v = np.array(tot["stereo"])
        print(f"stereo: {np.mean(v < 1.0) * 100:.0f} % of patches within 1 ¼-res px of the GT disparity, "
              f"{np.mean(v < 0.25) * 100:.0f} % within ¼")


if __name__ == "__main__":
    main()
