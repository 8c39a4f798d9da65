"""Reference modules with the exact state-dict keys of the official DEVO.pth (network.md §8.2).

Everything is plain fp32 PyTorch; the custom CUDA ops of the original (altcorr, fastba.neighbors,
torch_scatter) are re-implemented here in straightforward (slow) PyTorch/Python.
"""
import torch
import torch.nn as nn
import torch.nn.functional as F


def make_norm(kind, ch):
    if kind == "instance":
        return nn.InstanceNorm2d(ch)
    return nn.Sequential()


class ResidualBlock(nn.Module):
    def __init__(self, cin, cout, norm, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, padding=1, stride=stride)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1)
        self.norm1 = make_norm(norm, cout)
        self.norm2 = make_norm(norm, cout)
        self.downsample = None
        if stride != 1:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride), make_norm(norm, cout))

    def forward(self, x):
        y = F.relu(self.norm1(self.conv1(x)))
        y = F.relu(self.norm2(self.conv2(y)))
        if self.downsample is not None:
            x = self.downsample(x)
        return F.relu(x + y)


class BasicEncoder4Evs(nn.Module):
    def __init__(self, bins=5, output_dim=128, dim=32, norm_fn="instance"):
        super().__init__()
        self.norm1 = make_norm(norm_fn, dim)
        self.conv1 = nn.Conv2d(bins, dim, 7, stride=2, padding=3)
        self.layer1 = nn.Sequential(ResidualBlock(dim, dim, norm_fn, 1), ResidualBlock(dim, dim, norm_fn, 1))
        self.layer2 = nn.Sequential(ResidualBlock(dim, 2 * dim, norm_fn, 2), ResidualBlock(2 * dim, 2 * dim, norm_fn, 1))
        self.conv2 = nn.Conv2d(2 * dim, output_dim, 1)

    def forward(self, x):  # x: [N, bins, H, W]
        x = F.relu(self.norm1(self.conv1(x)))
        return self.conv2(self.layer2(self.layer1(x)))


class Scorer(nn.Module):
    def __init__(self, bins=5):
        super().__init__()
        self.scorer = nn.Sequential(
            nn.Conv2d(bins, 8, 3), nn.ReLU(), nn.Conv2d(8, 16, 3), nn.ReLU(),
            nn.Conv2d(16, 32, 3), nn.ReLU(), nn.Conv2d(32, 1, 3), nn.MaxPool2d(4, 4))

    def forward(self, x):
        return self.scorer(x)


class Patchifier(nn.Module):
    def __init__(self, bins, dim, dim_fnet, dim_inet):
        super().__init__()
        self.fnet = BasicEncoder4Evs(bins, dim_fnet, dim, "instance")
        self.inet = BasicEncoder4Evs(bins, dim_inet, dim, "none")
        self.scorer = Scorer(bins)


class GatedResidual(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.gate = nn.Sequential(nn.Linear(d, d), nn.Sigmoid())
        self.res = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, d))

    def forward(self, x):
        return x + self.gate(x) * self.res(x)


def group_ids(keys):
    """Dense group index per edge for a list of hashable keys (sorted distinct keys)."""
    uniq = sorted(set(keys))
    pos = {k: i for i, k in enumerate(uniq)}
    return torch.tensor([pos[k] for k in keys], dtype=torch.long), len(uniq)


class SoftAgg(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.f = nn.Linear(d, d)
        self.g = nn.Linear(d, d)
        self.h = nn.Linear(d, d)

    def forward(self, x, gid, ng):  # x: [E, d]
        a = self.g(x)
        fx = self.f(x)
        out = torch.zeros(ng, x.shape[1], dtype=x.dtype)
        for g in range(ng):
            m = gid == g
            w = torch.softmax(a[m], dim=0)
            out[g] = (w * fx[m]).sum(0)
        return self.h(out)[gid]


def neighbors(kk, jj):
    """fastba.neighbors (network.md §7.1): previous/next edge of the same patch by target frame."""
    E = len(kk)
    ix = [-1] * E
    jx = [-1] * E
    groups = {}
    for e in range(E):
        groups.setdefault(int(kk[e]), []).append(e)
    for edges in groups.values():
        edges = sorted(edges, key=lambda e: int(jj[e]))  # Python's sort is stable
        for t, e in enumerate(edges):
            if t > 0:
                ix[e] = edges[t - 1]
            if t + 1 < len(edges):
                jx[e] = edges[t + 1]
    return torch.tensor(ix), torch.tensor(jx)


class Update(nn.Module):
    def __init__(self, d, corr_dim=882):
        super().__init__()
        self.c1 = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, d))
        self.c2 = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, d))
        self.norm = nn.LayerNorm(d, eps=1e-3)
        self.agg_kk = SoftAgg(d)
        self.agg_ij = SoftAgg(d)
        self.gru = nn.Sequential(nn.LayerNorm(d, eps=1e-3), GatedResidual(d), nn.LayerNorm(d, eps=1e-3), GatedResidual(d))
        self.corr = nn.Sequential(nn.Linear(corr_dim, d), nn.ReLU(), nn.Linear(d, d), nn.LayerNorm(d, eps=1e-3), nn.ReLU(), nn.Linear(d, d))
        self.d = nn.Sequential(nn.ReLU(), nn.Linear(d, 2))
        self.w = nn.Sequential(nn.ReLU(), nn.Linear(d, 2), nn.Sigmoid())

    def forward(self, net, inp, corr, ii, jj, kk):  # [E, d], [E, d], [E, 882]
        net = net + inp + self.corr(corr)
        net = self.norm(net)
        ix, jx = neighbors(kk, jj)
        mix = (ix >= 0).float()[:, None]
        mjx = (jx >= 0).float()[:, None]
        net = net + self.c1(mix * net[ix.clamp(min=0)])
        net = net + self.c2(mjx * net[jx.clamp(min=0)])
        gid, ng = group_ids([int(k) for k in kk])
        net = net + self.agg_kk(net, gid, ng)
        gid, ng = group_ids([(int(i), int(j)) for i, j in zip(ii, jj)])
        net = net + self.agg_ij(net, gid, ng)
        net = self.gru(net)
        return net, self.d(net), self.w(net)


class EVONet(nn.Module):
    def __init__(self, bins=5, dim=32, dim_fnet=128, dim_inet=384):
        super().__init__()
        self.patchify = Patchifier(bins, dim, dim_fnet, dim_inet)
        self.update = Update(dim_inet)


# ---------------------------------------------------------------------------------------------
# Non-module pieces: voxel normalisation, patchify, correlation, patch selection
# ---------------------------------------------------------------------------------------------

def normalize_std(v):
    """network.md §1.2 over one [5, H, W] grid (fp32)."""
    nz = v != 0
    n = int(nz.sum())
    if n == 0:
        return v.clone()
    mean = v.sum() / n
    std = torch.sqrt((v * v).sum() / n - mean * mean)
    return torch.where(nz, (v - mean) / std, torch.zeros_like(v))


def voxel_grid(events, H, W, duration_us=50_000):
    """tracker.md §2.4: events = list of (t_us, x, y, p) with float rectified x, y."""
    V = torch.zeros(5, H, W, dtype=torch.float64)
    if not events:
        return V.float()
    t0 = events[0][0]
    for (t, x, y, p) in events:
        tau = (t - t0) * 4.0 / duration_us
        s = 1.0 if p else -1.0
        x0, y0, b0 = int(torch.floor(torch.tensor(x))), int(torch.floor(torch.tensor(y))), int(torch.floor(torch.tensor(tau)))
        for X in (x0, x0 + 1):
            for Y in (y0, y0 + 1):
                for B in (b0, b0 + 1):
                    if 0 <= X < W and 0 <= Y < H and 0 <= B < 5:
                        V[B, Y, X] += s * (1 - abs(X - x)) * (1 - abs(Y - y)) * (1 - abs(B - tau))
    return V.float()


def patchify(fmap, centres, r):
    """altcorr.patchify (network.md §5): fmap [C, h, w], centres [M, 2] (x, y) -> [M, C, 2r+1, 2r+1]."""
    C, h, w = fmap.shape
    side = 2 * r + 1
    pad = r + 2
    F_ = F.pad(fmap, (pad, pad, pad, pad))
    out = torch.zeros(len(centres), C, side, side)
    for m, (cx, cy) in enumerate(centres.tolist()):
        x0, y0 = int(torch.floor(torch.tensor(cx))), int(torch.floor(torch.tensor(cy)))
        fx, fy = cx - x0, cy - y0
        Wn = F_[:, y0 - r + pad:y0 + r + 2 + pad, x0 - r + pad:x0 + r + 2 + pad]
        out[m] = ((1 - fy) * (1 - fx) * Wn[:, :-1, :-1] + (1 - fy) * fx * Wn[:, :-1, 1:]
                  + fy * (1 - fx) * Wn[:, 1:, :-1] + fy * fx * Wn[:, 1:, 1:])
    return out


def bilinear_taps(F_, x, y, R):
    """Bilinear samples <.,F> window: returns [C, 2R+1 (oy), 2R+1 (ox)] of F at (x+ox, y+oy), zero padded."""
    C, h, w = F_.shape
    out = torch.zeros(C, 2 * R + 1, 2 * R + 1)
    for oy in range(-R, R + 1):
        for ox in range(-R, R + 1):
            xs, ys = x + ox, y + oy
            x0, y0 = int(torch.floor(torch.tensor(xs))), int(torch.floor(torch.tensor(ys)))
            fx, fy = xs - x0, ys - y0
            acc = torch.zeros(C)
            for (yy, xx, wgt) in ((y0, x0, (1 - fy) * (1 - fx)), (y0, x0 + 1, (1 - fy) * fx),
                                  (y0 + 1, x0, fy * (1 - fx)), (y0 + 1, x0 + 1, fy * fx)):
                if 0 <= yy < h and 0 <= xx < w:
                    acc = acc + wgt * F_[:, yy, xx]
            out[:, oy + R, ox + R] = acc
    return out


def correlation(gmap, fmaps, kk, jj, coords, R=3):
    """altcorr.corr, two levels (network.md §6). gmap [P, C, 3, 3]; fmaps list of [C, h, w];
    coords [E, 2, 3, 3]. Returns [E, 882] in the §6.3 layout [ox][oy][pr][pc][lvl]."""
    E = len(kk)
    out = torch.zeros(E, 2 * R + 1, 2 * R + 1, 3, 3, 2)  # [ox][oy][pr][pc][lvl]
    for e in range(E):
        g = gmap[kk[e]]
        f1 = fmaps[jj[e]]
        f2 = F.avg_pool2d(f1[None], 4, 4)[0]
        for lvl, (Fl, s) in enumerate(((f1, 1.0), (f2, 4.0))):
            for pr in range(3):
                for pc in range(3):
                    x = float(coords[e, 0, pr, pc]) / s
                    y = float(coords[e, 1, pr, pc]) / s
                    win = bilinear_taps(Fl, x, y, R)  # [C, oy, ox]
                    val = torch.einsum("c,cyx->xy", g[:, pr, pc], win)
                    out[e, :, :, pr, pc, lvl] = val
    return out.reshape(E, -1)


def correlation_r0(gmap, fmaps, kk, jj, coords):
    E = len(kk)
    out = torch.zeros(E, 3, 3)
    for e in range(E):
        g = gmap[kk[e]]
        f1 = fmaps[jj[e]]
        for pr in range(3):
            for pc in range(3):
                win = bilinear_taps(f1, float(coords[e, 0, pr, pc]), float(coords[e, 1, pr, pc]), 0)
                out[e, pr, pc] = (g[:, pr, pc] * win[:, 0, 0]).sum()
    return out


def _draw(weights, u, remove):
    total = sum(weights)
    target = u * total
    acc = 0.0
    pick = None
    for i, w in enumerate(weights):
        if w <= 0.0:
            continue
        acc += w
        pick = i
        if acc > target:
            break
    if pick is None:
        pick = 0
    if remove:
        weights[pick] = 0.0
    return pick


def select_patches(scores, M, uniforms):
    """network.md §4 (multi, grid) with draws driven by `uniforms` (same rule as sdevo's
    PatchSelector: first index whose running weight sum exceeds u * total, in float64)."""
    S = scores.double()
    hs, ws = S.shape
    f = 8
    pad_h, pad_w = (f - hs % f) % f, (f - ws % f) % f
    top, left = pad_h // 2, pad_w // 2
    Sp = F.pad(S, (left, pad_w - left, top, pad_h - top))
    hp, wp = Sp.shape
    A = F.avg_pool2d(Sp[None, None], 4, 4)[0, 0]
    h1, w1 = A.shape
    h2, w2 = h1 // 2, w1 // 2
    per = M // 4
    u = iter(uniforms)
    cells = [0] * M
    for q in range(4):
        oy, ox = (q // 2) * h2, (q % 2) * w2
        wts = [float(A[oy + y, ox + x]) + 1e-7 for y in range(h2) for x in range(w2)]
        for d in range(per):
            idx = _draw(wts, next(u), True)
            cells[d * 4 + q] = (idx // w2 + oy) * w1 + idx % w2 + ox
    Spp = F.pad(Sp, (1, 1, 1, 1))
    out = []
    for c in cells:
        cy, cx = c // w1, c % w1
        win = Spp[4 * cy:4 * cy + 4, 4 * cx:4 * cx + 4].reshape(-1)
        wts = [float(v) + 1e-7 for v in win]
        k = _draw(wts, next(u), False)
        yp, xp = 4 * cy + k // 4, 4 * cx + k % 4
        x = min(max(xp - left, 0), ws - 1)
        y = min(max(yp - top, 0), hs - 1)
        out.append((x + 1.0, y + 1.0))
    return torch.tensor(out)
