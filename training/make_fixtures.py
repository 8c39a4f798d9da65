"""Writes the parity fixtures under tests/data/net/ (see the README there).

    training/.venv/bin/python training/make_fixtures.py

Deterministic (seeded); rerunning rewrites identical inputs and outputs up to PyTorch's own
kernel differences between versions.
"""
import os
import sys

import numpy as np
import torch
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(__file__))
from devo_ref.model import (EVONet, correlation, correlation_r0, normalize_std, patchify,  # noqa: E402
                            select_patches, voxel_grid)

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "data", "net")


def randomize(model, gen, bias_scale=0.1):
    """Default PyTorch init, then random biases and LayerNorm affines so no term is trivially 0/1."""
    for name, p in model.named_parameters():
        with torch.no_grad():
            if name.endswith("bias"):
                p.copy_(torch.randn(p.shape, generator=gen) * bias_scale)
            elif ("norm" in name or "gru.0" in name or "gru.2" in name or "corr.3" in name) and p.dim() == 1:
                p.copy_(1.0 + 0.2 * torch.randn(p.shape, generator=gen))


def small_model():
    gen = torch.Generator().manual_seed(7)
    torch.manual_seed(7)
    m = EVONet(bins=5, dim=8, dim_fnet=16, dim_inet=32).eval()
    randomize(m, gen)
    return m


def write_checkpoints(model):
    sd = model.state_dict()
    assert len(sd) == 102, len(sd)
    # (a) a full training checkpoint in the official layout: steps, model_state_dict, Adam state
    #     with two moments per parameter, and an LR scheduler.
    opt = torch.optim.AdamW(model.parameters(), lr=8e-5)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 8e-5, 1000, pct_start=0.01, cycle_momentum=False,
                                                anneal_strategy="linear")
    loss = sum((p.float() ** 2).sum() for p in model.parameters())
    loss.backward()
    opt.step()
    sched.step()
    opt.zero_grad()
    # Undo the optimiser step on the weights so the checkpoint matches the fixture outputs.
    model.load_state_dict(sd_copy)
    ckpt = {"steps": 1, "model_state_dict": model.state_dict(),
            "optimizer_state_dict": opt.state_dict(), "scheduler_state_dict": sched.state_dict()}
    torch.save(ckpt, os.path.join(OUT, "small_checkpoint.pth"))
    # (b) a legacy DDP state dict: `module.` prefixes, a stale `update.lmbda`, fp16 tensors.
    legacy = {"module." + k: v.half() for k, v in model.state_dict().items()}
    legacy["module.update.lmbda"] = torch.tensor([1e-4]).half()
    torch.save(legacy, os.path.join(OUT, "small_legacy_fp16.pth"))
    # (c) safetensors of the same weights.
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, os.path.join(OUT, "small.safetensors"))


def random_events(n, H, W, gen):
    t = torch.sort(torch.randint(0, 50_000, (n,), generator=gen)).values
    t[0] = 0
    x = torch.rand(n, generator=gen) * (W + 2) - 1.0
    y = torch.rand(n, generator=gen) * (H + 2) - 1.0
    p = torch.rand(n, generator=gen) < 0.55
    return t, x, y, p


def main():
    os.makedirs(OUT, exist_ok=True)
    torch.set_num_threads(1)
    global sd_copy
    model = small_model()
    sd_copy = {k: v.clone() for k, v in model.state_dict().items()}
    write_checkpoints(model)
    model = small_model()
    gen = torch.Generator().manual_seed(11)

    # Voxel grid from float rectified events, then the std normalisation.
    H, W = 64, 96
    t, x, y, p = random_events(3000, H, W, gen)
    ev = list(zip(t.tolist(), x.tolist(), y.tolist(), p.tolist()))
    raw = voxel_grid(ev, H, W)
    vox = normalize_std(raw)

    with torch.no_grad():
        pf = model.patchify
        fmap = pf.fnet(vox[None]) [0] / 4.0
        imap = pf.inet(vox[None])[0] / 4.0
        scores = torch.sigmoid(pf.scorer(vox[None]))[0, 0]
        # A second frame for the correlation targets.
        t2, x2, y2, p2 = random_events(3000, H, W, gen)
        vox2 = normalize_std(voxel_grid(list(zip(t2.tolist(), x2.tolist(), y2.tolist(), p2.tolist())), H, W))
        fmap2 = pf.fnet(vox2[None])[0] / 4.0

        M = 16
        uniforms = torch.rand(M + M, generator=gen).double()  # exact in f32 too
        centres = select_patches(scores, M, uniforms.tolist())
        gmap = patchify(fmap, centres, 1)            # [M, C, 3, 3]
        ipatch = patchify(imap, centres, 0)[:, :, 0, 0]  # [M, dim_inet]
        frac = centres + torch.rand(M, 2, generator=gen) - 0.5
        gmap_frac = patchify(fmap, frac, 1)

        # Correlation: 12 edges, patch / frame indices and target coordinates (some off-map).
        h, w = fmap.shape[1:]
        E = 12
        kk = torch.tensor([0, 0, 0, 3, 3, 5, 7, 7, 7, 7, 9, 15])
        jj = torch.tensor([1, 0, 1, 0, 1, 1, 0, 1, 1, 0, 1, 0])
        ii = torch.tensor([0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1])
        base = centres[kk]
        grid = torch.stack(torch.meshgrid(torch.arange(3.0) - 1, torch.arange(3.0) - 1, indexing="ij"), 0)
        coords = torch.zeros(E, 2, 3, 3)
        shift = (torch.rand(E, 2, generator=gen) - 0.5) * 12.0
        coords[:, 0] = base[:, 0, None, None] + grid[1] + shift[:, 0, None, None]
        coords[:, 1] = base[:, 1, None, None] + grid[0] + shift[:, 1, None, None]
        coords[3] += torch.tensor([w + 2.0, 0.0])[:, None, None]  # partly off the map
        fmaps = [fmap, fmap2]
        corr = correlation(gmap, fmaps, kk.tolist(), jj.tolist(), coords)
        corr0 = correlation_r0(gmap, fmaps, kk.tolist(), jj.tolist(), coords)

        # One update step on that small graph.
        net = torch.randn(E, imap.shape[0], generator=gen) * 0.5
        net[5] = 0.0
        inp = ipatch[kk]
        net_out, delta, weight = model.update(net, inp, corr, ii, jj, kk)

    f = lambda a: a.contiguous().float()  # noqa: E731
    save_file({
        "events_t": f(t.float()), "events_x": f(x), "events_y": f(y), "events_p": f(p.float()),
        "voxels_raw": f(raw), "voxels": f(vox), "voxels2": f(vox2),
        "fmap": f(fmap), "imap": f(imap), "scores": f(scores), "fmap2": f(fmap2),
        "uniforms": uniforms.contiguous(), "centres": f(centres),
        "gmap": f(gmap), "ipatch": f(ipatch), "centres_frac": f(frac), "gmap_frac": f(gmap_frac),
        "kk": f(kk.float()), "jj": f(jj.float()), "ii": f(ii.float()), "coords": f(coords),
        "corr": f(corr), "corr_r0": f(corr0),
        "net": f(net), "inp": f(inp), "net_out": f(net_out), "delta": f(delta), "weight": f(weight),
    }, os.path.join(OUT, "small_io.safetensors"))

    # Full-size encoders (official widths) on a small input; weights stored as fp16 (the reference
    # computes with the same fp16-rounded weights in fp32).
    torch.manual_seed(3)
    full = EVONet(bins=5, dim=32, dim_fnet=128, dim_inet=384).eval()
    randomize(full, torch.Generator().manual_seed(5))
    enc = {k: v.half() for k, v in full.state_dict().items() if k.startswith("patchify.")}
    full.load_state_dict({**full.state_dict(), **{k: v.float() for k, v in enc.items()}})
    save_file({k: v.contiguous() for k, v in enc.items()}, os.path.join(OUT, "full_encoders_fp16.safetensors"))
    # 32×128: wide enough (quarter-res width 32) that every layer takes its fast path.
    vf = normalize_std(voxel_grid(ev, 32, 128))
    with torch.no_grad():
        save_file({
            "voxels": f(vf),
            "fmap": f(full.patchify.fnet(vf[None])[0] / 4.0),
            "imap": f(full.patchify.inet(vf[None])[0] / 4.0),
            "scores": f(torch.sigmoid(full.patchify.scorer(vf[None]))[0, 0]),
        }, os.path.join(OUT, "full_encoders_io.safetensors"))
    for n in sorted(os.listdir(OUT)):
        print(f"{n}: {os.path.getsize(os.path.join(OUT, n))} bytes")


if __name__ == "__main__":
    main()
