//! WGSL compute kernels. Every kernel reads its sizes from a 64-byte uniform `p` (four `vec4<u32>`
//! at binding 0); storage buffers follow at bindings 1…. All tensors are f32 except the
//! correlation data (pyramid levels and matching patches) and the voxel grid, whose element type
//! is the alias `st` (`xt` in the convolution reading the voxels): `f32`, or `f16` (with
//! `enable f16;`) when the engine runs in fp16 ([`Precision`](crate::Precision)). Values of type `st` are widened to f32 on load, so every
//! sum accumulates in f32.

/// Shared header: the parameter block and a finiteness test.
pub(crate) const HEADER: &str = r#"
struct P { a: vec4<u32>, b: vec4<u32>, c: vec4<u32>, d: vec4<u32> }
@group(0) @binding(0) var<uniform> p: P;
fn finite(x: f32) -> bool { return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u; }
"#;

/// Convolution as a tiled implicit GEMM: `y[o][n] = Σ_k W[o][k] · im2col(x)[k][n] + b[o]`, with
/// `k = (ci, ky, kx)` and `n = (oy, ox)`. A 16×16 workgroup computes a 64 (out channels) × 64
/// (pixels) tile, each thread 4×4 outputs, staging 16-deep slices of both operands in workgroup
/// memory; the im2col gather (with zero padding) happens while loading the pixel tile.
/// The input's element type is `xt`: f32, or the correlation data's `st` for the voxel grid
/// ([`K::ConvV`](crate::ctx::K)).
/// a = (cin, h, w, cout), b = (ho, wo, k, stride), c = (pad, relu, in_off, out_off).
pub(crate) const CONV: &str = r#"
@group(0) @binding(1) var<storage, read> x: array<xt>;
@group(0) @binding(2) var<storage, read> wt: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
const TM: u32 = 64u;
const TN: u32 = 64u;
const TK: u32 = 16u;
var<workgroup> As: array<f32, 1024>;
var<workgroup> Bs: array<f32, 1024>;
@compute @workgroup_size(16, 16)
fn main(@builtin(local_invocation_id) l: vec3<u32>, @builtin(workgroup_id) g: vec3<u32>) {
  let cin = p.a.x; let h = p.a.y; let w = p.a.z; let cout = p.a.w;
  let ho = p.b.x; let wo = p.b.y; let k = p.b.z; let stride = p.b.w;
  let pad = i32(p.c.x); let relu = p.c.y; let in_off = p.c.z; let out_off = p.c.w;
  let kk = k * k;
  let K = cin * kk;
  let N = ho * wo;
  let m0 = g.y * TM;
  let n0 = g.x * TN;
  let tid = l.y * 16u + l.x;
  var acc: array<f32, 16>;
  for (var i = 0u; i < 16u; i++) { acc[i] = 0.0; }
  for (var k0 = 0u; k0 < K; k0 += TK) {
    for (var j = 0u; j < 4u; j++) {
      let i = tid + 256u * j;
      let tk = i / TM;
      let tm = i % TM;
      let m = m0 + tm;
      let kx = k0 + tk;
      var v = 0.0;
      if (m < cout && kx < K) { v = wt[m * K + kx]; }
      As[tk * TM + tm] = v;
    }
    for (var j = 0u; j < 4u; j++) {
      let i = tid + 256u * j;
      let tk = i / TN;
      let tn = i % TN;
      let n = n0 + tn;
      let kx = k0 + tk;
      var v = 0.0;
      if (n < N && kx < K) {
        let ci = kx / kk;
        let r = kx % kk;
        let ky = r / k;
        let kx2 = r % k;
        let oy = n / wo;
        let ox = n % wo;
        let iy = i32(oy * stride + ky) - pad;
        let ix = i32(ox * stride + kx2) - pad;
        if (iy >= 0 && ix >= 0 && iy < i32(h) && ix < i32(w)) {
          v = f32(x[in_off + (ci * h + u32(iy)) * w + u32(ix)]);
        }
      }
      Bs[tk * TN + tn] = v;
    }
    workgroupBarrier();
    for (var t = 0u; t < TK; t++) {
      var a: array<f32, 4>;
      var b: array<f32, 4>;
      for (var i = 0u; i < 4u; i++) { a[i] = As[t * TM + l.y + 16u * i]; }
      for (var j = 0u; j < 4u; j++) { b[j] = Bs[t * TN + l.x + 16u * j]; }
      for (var i = 0u; i < 4u; i++) {
        for (var j = 0u; j < 4u; j++) { acc[i * 4u + j] = fma(a[i], b[j], acc[i * 4u + j]); }
      }
    }
    workgroupBarrier();
  }
  for (var i = 0u; i < 4u; i++) {
    let m = m0 + l.y + 16u * i;
    if (m >= cout) { continue; }
    for (var j = 0u; j < 4u; j++) {
      let n = n0 + l.x + 16u * j;
      if (n >= N) { continue; }
      var v = acc[i * 4u + j] + bias[m];
      if (relu != 0u) { v = max(v, 0.0); }
      y[out_off + m * N + n] = v;
    }
  }
}
"#;

/// Linear layer as a tiled GEMM: `y[r][o] (+)= Σ_i x[r][i] · W[o][i] + b[o]`.
/// a = (rows, d_in, d_out, mode) with mode 0 = bias, 1 = bias + ReLU, 2 = accumulate into y.
pub(crate) const LINEAR: &str = r#"
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> wt: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
const TM: u32 = 64u;
const TN: u32 = 64u;
const TK: u32 = 16u;
var<workgroup> As: array<f32, 1024>;
var<workgroup> Bs: array<f32, 1024>;
@compute @workgroup_size(16, 16)
fn main(@builtin(local_invocation_id) l: vec3<u32>, @builtin(workgroup_id) g: vec3<u32>) {
  let M = p.a.x; let K = p.a.y; let N = p.a.z; let mode = p.a.w;
  let m0 = g.y * TM;
  let n0 = g.x * TN;
  let tid = l.y * 16u + l.x;
  var acc: array<f32, 16>;
  for (var i = 0u; i < 16u; i++) { acc[i] = 0.0; }
  for (var k0 = 0u; k0 < K; k0 += TK) {
    for (var j = 0u; j < 4u; j++) {
      let i = tid + 256u * j;
      // A tile [TK][TM] from rows of x: consecutive threads walk k (contiguous in x).
      let tk = i % TK;
      let tm = i / TK;
      let m = m0 + tm;
      let kx = k0 + tk;
      var v = 0.0;
      if (m < M && kx < K) { v = x[m * K + kx]; }
      As[tk * TM + tm] = v;
    }
    for (var j = 0u; j < 4u; j++) {
      let i = tid + 256u * j;
      let tk = i % TK;
      let tn = i / TK;
      let n = n0 + tn;
      let kx = k0 + tk;
      var v = 0.0;
      if (n < N && kx < K) { v = wt[n * K + kx]; }
      Bs[tk * TN + tn] = v;
    }
    workgroupBarrier();
    for (var t = 0u; t < TK; t++) {
      var a: array<f32, 4>;
      var b: array<f32, 4>;
      for (var i = 0u; i < 4u; i++) { a[i] = As[t * TM + l.y + 16u * i]; }
      for (var j = 0u; j < 4u; j++) { b[j] = Bs[t * TN + l.x + 16u * j]; }
      for (var i = 0u; i < 4u; i++) {
        for (var j = 0u; j < 4u; j++) { acc[i * 4u + j] = fma(a[i], b[j], acc[i * 4u + j]); }
      }
    }
    workgroupBarrier();
  }
  for (var i = 0u; i < 4u; i++) {
    let m = m0 + l.y + 16u * i;
    if (m >= M) { continue; }
    for (var j = 0u; j < 4u; j++) {
      let n = n0 + l.x + 16u * j;
      if (n >= N) { continue; }
      var v = acc[i * 4u + j] + bias[n];
      if (mode == 1u) { v = max(v, 0.0); }
      if (mode == 2u) { v = v + y[m * N + n]; }
      y[m * N + n] = v;
    }
  }
}
"#;

/// Instance-norm statistics: one workgroup per channel writes `(mean, 1/sqrt(var + 1e-5))`
/// (biased variance, two passes). a = (plane, off).
pub(crate) const INORM_STATS: &str = r#"
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> stats: array<f32>;
var<workgroup> red: array<f32, 256>;
@compute @workgroup_size(256)
fn main(@builtin(local_invocation_id) l: vec3<u32>, @builtin(workgroup_id) g: vec3<u32>) {
  let plane = p.a.x;
  let base = p.a.y + g.x * plane;
  var s = 0.0;
  for (var i = l.x; i < plane; i += 256u) { s += x[base + i]; }
  red[l.x] = s;
  workgroupBarrier();
  for (var st = 128u; st > 0u; st >>= 1u) {
    if (l.x < st) { red[l.x] += red[l.x + st]; }
    workgroupBarrier();
  }
  let mean = red[0] / f32(plane);
  workgroupBarrier();
  var q = 0.0;
  for (var i = l.x; i < plane; i += 256u) { let d = x[base + i] - mean; q += d * d; }
  red[l.x] = q;
  workgroupBarrier();
  for (var st = 128u; st > 0u; st >>= 1u) {
    if (l.x < st) { red[l.x] += red[l.x + st]; }
    workgroupBarrier();
  }
  if (l.x == 0u) {
    stats[2u * g.x] = mean;
    stats[2u * g.x + 1u] = inverseSqrt(red[0] / f32(plane) + 1e-5);
  }
}
"#;

/// In place `x ← ReLU((x − mean_c) · rstd_c)`. a = (plane, total).
pub(crate) const NORM_RELU: &str = r#"
@group(0) @binding(1) var<storage, read> stats: array<f32>;
@group(0) @binding(2) var<storage, read_write> x: array<f32>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let i = gid.x + gid.y * nw.x * 256u;
  if (i >= p.a.y) { return; }
  let c = i / p.a.x;
  x[i] = max((x[i] - stats[2u * c]) * stats[2u * c + 1u], 0.0);
}
"#;

/// Residual-block tail, in place on `y`: `y ← ReLU(N_s(s) + ReLU(N_y(y)))`, each norm optional.
/// a = (plane, total, norm_y, norm_s).
pub(crate) const RESIDUAL: &str = r#"
@group(0) @binding(1) var<storage, read> s: array<f32>;
@group(0) @binding(2) var<storage, read> ystats: array<f32>;
@group(0) @binding(3) var<storage, read> sstats: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let i = gid.x + gid.y * nw.x * 256u;
  if (i >= p.a.y) { return; }
  let c = i / p.a.x;
  var yv = y[i];
  if (p.a.z != 0u) { yv = (yv - ystats[2u * c]) * ystats[2u * c + 1u]; }
  var sv = s[i];
  if (p.a.w != 0u) { sv = (sv - sstats[2u * c]) * sstats[2u * c + 1u]; }
  y[i] = max(sv + max(yv, 0.0), 0.0);
}
"#;

/// Scorer tail: 4×4 max-pool (stride 4, floor) then sigmoid. a = (ih, iw, ph, pw).
pub(crate) const MAXPOOL_SIGMOID: &str = r#"
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
  let iw = p.a.y; let ph = p.a.z; let pw = p.a.w;
  let i = gid.x;
  if (i >= ph * pw) { return; }
  let r = i / pw; let c = i % pw;
  var best = -3.0e38;
  for (var dy = 0u; dy < 4u; dy++) {
    for (var dx = 0u; dx < 4u; dx++) { best = max(best, x[(4u * r + dy) * iw + 4u * c + dx]); }
  }
  y[i] = 1.0 / (1.0 + exp(-best));
}
"#;

/// Level 1 of the correlation pyramid: planar `[c][h][w]` → channel-last `[h][w][c]` at `out_off`.
/// a = (c, h, w, out_off).
pub(crate) const PYR_L1: &str = r#"
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<st>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let c = p.a.x; let hw = p.a.y * p.a.z;
  let i = gid.x + gid.y * nw.x * 256u;
  if (i >= c * hw) { return; }
  let px = i / c; let ch = i % c;
  y[p.a.w + i] = st(x[ch * hw + px]);
}
"#;

/// Level 2: 4×4 average pool (stride 4, floor) of a channel-last level 1.
/// a = (c, h, w, in_off), b = (out_off).
pub(crate) const PYR_L2: &str = r#"
@group(0) @binding(1) var<storage, read> x: array<st>;
@group(0) @binding(2) var<storage, read_write> y: array<st>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let c = p.a.x; let w = p.a.z;
  let h2 = p.a.y / 4u; let w2 = w / 4u;
  let i = gid.x + gid.y * nw.x * 256u;
  if (i >= c * h2 * w2) { return; }
  let ch = i % c; let cell = i / c;
  let yy = cell / w2; let xx = cell % w2;
  var s = 0.0;
  for (var dy = 0u; dy < 4u; dy++) {
    for (var dx = 0u; dx < 4u; dx++) {
      s += f32(x[p.a.w + ((4u * yy + dy) * w + 4u * xx + dx) * c + ch]);
    }
  }
  y[p.b.x + i] = st(s * (1.0 / 16.0));
}
"#;

/// Bilinear patch extraction (network.md §5), zero outside the map. The source is channel-last
/// (`src_cl = 1`, a pyramid level 1) or planar. Output `[M][c][s][s]` or `[M][s][s][c]`
/// (`out_cl = 1`) starting at `out_off`. a = (c, h, w, r), b = (m, src_cl, out_cl, src_off),
/// c = (out_off).
pub(crate) const PATCHIFY: &str = r#"
@group(0) @binding(1) var<storage, read> src: array<st>;
@group(0) @binding(2) var<storage, read> centres: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<st>;
fn at(ch: u32, yy: i32, xx: i32) -> f32 {
  let c = p.a.x; let h = p.a.y; let w = p.a.z;
  if (yy < 0 || xx < 0 || yy >= i32(h) || xx >= i32(w)) { return 0.0; }
  if (p.b.y != 0u) { return f32(src[p.b.w + (u32(yy) * w + u32(xx)) * c + ch]); }
  return f32(src[p.b.w + (ch * h + u32(yy)) * w + u32(xx)]);
}
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let c = p.a.x; let r = p.a.w; let side = 2u * r + 1u; let ss = side * side;
  let i = gid.x + gid.y * nw.x * 256u;
  if (i >= p.b.x * c * ss) { return; }
  var m: u32; var ch: u32; var a: u32; var b: u32;
  if (p.b.z != 0u) {
    ch = i % c; let t = i / c; b = t % side; a = (t / side) % side; m = t / ss;
  } else {
    b = i % side; a = (i / side) % side; ch = (i / ss) % c; m = i / (ss * c);
  }
  let cx = centres[2u * m]; let cy = centres[2u * m + 1u];
  let x0 = floor(cx); let y0 = floor(cy);
  let fx = cx - x0; let fy = cy - y0;
  let yy = i32(y0) - i32(r) + i32(a);
  let xx = i32(x0) - i32(r) + i32(b);
  let v = (1.0 - fy) * (1.0 - fx) * at(ch, yy, xx) + (1.0 - fy) * fx * at(ch, yy, xx + 1)
        + fy * (1.0 - fx) * at(ch, yy + 1, xx) + fy * fx * at(ch, yy + 1, xx + 1);
  y[p.c.x + i] = st(v);
}
"#;

/// Correlation, radius 3, both levels (network.md §6). One 64-thread workgroup per (edge, patch
/// pixel, level): the 8×8 integer-tap dot products go to workgroup memory, then 49 threads blend
/// them bilinearly into the `[ox][oy][pr][pc][lvl]` layout.
/// a = (c, h, w, edges), b = (slot_l1, slot_l2).
pub(crate) const CORR: &str = r#"
@group(0) @binding(1) var<storage, read> gmap: array<st>;
@group(0) @binding(2) var<storage, read> l1: array<st>;
@group(0) @binding(3) var<storage, read> l2: array<st>;
@group(0) @binding(4) var<storage, read> edges: array<u32>;
@group(0) @binding(5) var<storage, read> coords: array<f32>;
@group(0) @binding(6) var<storage, read_write> out: array<f32>;
var<workgroup> taps: array<f32, 64>;
@compute @workgroup_size(64)
fn main(@builtin(local_invocation_id) l: vec3<u32>, @builtin(workgroup_id) g: vec3<u32>) {
  let c = p.a.x;
  let e = g.x; let pp = g.y; let lvl = g.z;
  let pat = edges[2u * e]; let frame = edges[2u * e + 1u];
  var h = p.a.y; var w = p.a.z; var scale = 1.0;
  if (lvl == 1u) { h = h / 4u; w = w / 4u; scale = 0.25; }
  let xr = coords[e * 18u + pp] * scale;
  let yr = coords[e * 18u + 9u + pp] * scale;
  let ok = finite(xr) && finite(yr);
  let xc = clamp(xr, -1.0e6, 1.0e6);
  let yc = clamp(yr, -1.0e6, 1.0e6);
  let x0 = floor(xc); let y0 = floor(yc);
  let bx = i32(x0) - 3; let by = i32(y0) - 3;
  let ty = i32(l.x / 8u); let tx = i32(l.x % 8u);
  let yy = by + ty; let xx = bx + tx;
  var v = 0.0;
  if (ok && yy >= 0 && xx >= 0 && yy < i32(h) && xx < i32(w)) {
    let gb = (pat * 9u + pp) * c;
    var fb: u32;
    if (lvl == 0u) { fb = frame * p.b.x + (u32(yy) * w + u32(xx)) * c; }
    else { fb = frame * p.b.y + (u32(yy) * w + u32(xx)) * c; }
    for (var k = 0u; k < c; k++) {
      if (lvl == 0u) { v = fma(f32(gmap[gb + k]), f32(l1[fb + k]), v); }
      else { v = fma(f32(gmap[gb + k]), f32(l2[fb + k]), v); }
    }
  }
  taps[l.x] = v;
  workgroupBarrier();
  if (l.x < 49u) {
    let oyi = l.x / 7u; let oxi = l.x % 7u;
    var r = 0.0;
    if (ok) {
      let fx = xc - x0; let fy = yc - y0;
      let t = oyi * 8u + oxi;
      r = (1.0 - fy) * (1.0 - fx) * taps[t] + (1.0 - fy) * fx * taps[t + 1u]
        + fy * (1.0 - fx) * taps[t + 8u] + fy * fx * taps[t + 9u];
    }
    out[e * 882u + ((oxi * 7u + oyi) * 9u + pp) * 2u + lvl] = r;
  }
}
"#;

/// Radius-0 correlation on level 1 (block matching, network.md §6.5): `out[e][p]`.
/// a = (c, h, w, edges), b = (slot_l1).
pub(crate) const CORR_R0: &str = r#"
@group(0) @binding(1) var<storage, read> gmap: array<st>;
@group(0) @binding(2) var<storage, read> l1: array<st>;
@group(0) @binding(3) var<storage, read> edges: array<u32>;
@group(0) @binding(4) var<storage, read> coords: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;
fn tap(gb: u32, frame: u32, yy: i32, xx: i32) -> f32 {
  let c = p.a.x; let h = p.a.y; let w = p.a.z;
  if (yy < 0 || xx < 0 || yy >= i32(h) || xx >= i32(w)) { return 0.0; }
  let fb = frame * p.b.x + (u32(yy) * w + u32(xx)) * c;
  var v = 0.0;
  for (var k = 0u; k < c; k++) { v = fma(f32(gmap[gb + k]), f32(l1[fb + k]), v); }
  return v;
}
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
  let i = gid.x;
  if (i >= p.a.w * 9u) { return; }
  let e = i / 9u; let pp = i % 9u;
  let pat = edges[2u * e]; let frame = edges[2u * e + 1u];
  let x = coords[e * 18u + pp]; let y = coords[e * 18u + 9u + pp];
  if (!(finite(x) && finite(y))) { out[i] = 0.0; return; }
  let xc = clamp(x, -1.0e6, 1.0e6); let yc = clamp(y, -1.0e6, 1.0e6);
  let x0 = floor(xc); let y0 = floor(yc);
  let fx = xc - x0; let fy = yc - y0;
  let xi = i32(x0); let yi = i32(y0);
  let gb = (pat * 9u + pp) * p.a.x;
  out[i] = (1.0 - fy) * (1.0 - fx) * tap(gb, frame, yi, xi) + (1.0 - fy) * fx * tap(gb, frame, yi, xi + 1)
         + fy * (1.0 - fx) * tap(gb, frame, yi + 1, xi) + fy * fx * tap(gb, frame, yi + 1, xi + 1);
}
"#;

/// Block-matching scores with the candidates generated on the device (tracker.md §8.1): patch
/// `q` is `bm[q] = (patch, ring slot, centre x bits, centre y bits)` and its candidate `s` is the
/// radius-0 correlation of the patch's centre feature at `(cx − offsets[s], cy)` on level 1, the
/// same arithmetic as [`CORR_R0`] at patch pixel 4. `out[q][s]`.
/// a = (c, h, w, patches), b = (slot_l1, candidates).
pub(crate) const BM_SCORES: &str = r#"
@group(0) @binding(1) var<storage, read> gmap: array<st>;
@group(0) @binding(2) var<storage, read> l1: array<st>;
@group(0) @binding(3) var<storage, read> bm: array<u32>;
@group(0) @binding(4) var<storage, read> offsets: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;
fn tap(gb: u32, frame: u32, yy: i32, xx: i32) -> f32 {
  let c = p.a.x; let h = p.a.y; let w = p.a.z;
  if (yy < 0 || xx < 0 || yy >= i32(h) || xx >= i32(w)) { return 0.0; }
  let fb = frame * p.b.x + (u32(yy) * w + u32(xx)) * c;
  var v = 0.0;
  for (var k = 0u; k < c; k++) { v = fma(f32(gmap[gb + k]), f32(l1[fb + k]), v); }
  return v;
}
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let i = gid.x + gid.y * nw.x * 64u;
  let n = p.b.y;
  if (i >= p.a.w * n) { return; }
  let q = i / n; let s = i % n;
  let pat = bm[4u * q]; let frame = bm[4u * q + 1u];
  let x = bitcast<f32>(bm[4u * q + 2u]) - offsets[s]; let y = bitcast<f32>(bm[4u * q + 3u]);
  if (!(finite(x) && finite(y))) { out[i] = 0.0; return; }
  let xc = clamp(x, -1.0e6, 1.0e6); let yc = clamp(y, -1.0e6, 1.0e6);
  let x0 = floor(xc); let y0 = floor(yc);
  let fx = xc - x0; let fy = yc - y0;
  let xi = i32(x0); let yi = i32(y0);
  let gb = (pat * 9u + 4u) * p.a.x;
  out[i] = (1.0 - fy) * (1.0 - fx) * tap(gb, frame, yi, xi) + (1.0 - fy) * fx * tap(gb, frame, yi, xi + 1)
         + fy * (1.0 - fx) * tap(gb, frame, yi + 1, xi) + fy * fx * tap(gb, frame, yi + 1, xi + 1);
}
"#;

/// Block matching reduced per patch: over the scores `sc[q][0..n]` the first maximum among the
/// finite ones (`best`, `u32::MAX` when none is finite) and the score bits at `best − step`,
/// `best`, `best + step` (a NaN where the candidate does not exist): `out[q] = (best, lo, mid,
/// hi)`. a = (patches, n, step).
pub(crate) const BM_BEST: &str = r#"
@group(0) @binding(1) var<storage, read> sc: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<u32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let q = gid.x + gid.y * nw.x * 64u;
  if (q >= p.a.x) { return; }
  let n = p.a.y; let step = p.a.z;
  let none = 0xffffffffu;
  var best = none; var bv = 0.0;
  for (var s = 0u; s < n; s++) {
    let v = sc[q * n + s];
    if (finite(v) && (best == none || v > bv)) { best = s; bv = v; }
  }
  let nan = 0x7fc00000u;
  var lo = nan; var mid = nan; var hi = nan;
  if (best != none) {
    mid = bitcast<u32>(bv);
    if (best >= step) { lo = bitcast<u32>(sc[q * n + best - step]); }
    if (best + step < n) { hi = bitcast<u32>(sc[q * n + best + step]); }
  }
  out[4u * q] = best; out[4u * q + 1u] = lo; out[4u * q + 2u] = mid; out[4u * q + 3u] = hi;
}
"#;

/// LayerNorm over rows of `d`, in place, eps 1e-3, optional ReLU; one 64-thread workgroup per
/// row (workgroups laid out 2-D for large row counts). a = (rows, d, relu).
pub(crate) const LAYERNORM: &str = r#"
@group(0) @binding(1) var<storage, read> lw: array<f32>;
@group(0) @binding(2) var<storage, read> lb: array<f32>;
@group(0) @binding(3) var<storage, read_write> x: array<f32>;
var<workgroup> red: array<f32, 64>;
@compute @workgroup_size(64)
fn main(@builtin(local_invocation_id) l: vec3<u32>, @builtin(workgroup_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let row = g.x + g.y * nw.x;
  let d = p.a.y;
  let valid = row < p.a.x;
  let base = row * d;
  var s = 0.0;
  if (valid) { for (var i = l.x; i < d; i += 64u) { s += x[base + i]; } }
  red[l.x] = s;
  workgroupBarrier();
  for (var st = 32u; st > 0u; st >>= 1u) {
    if (l.x < st) { red[l.x] += red[l.x + st]; }
    workgroupBarrier();
  }
  let mean = red[0] / f32(d);
  workgroupBarrier();
  var q = 0.0;
  if (valid) { for (var i = l.x; i < d; i += 64u) { let t = x[base + i] - mean; q += t * t; } }
  red[l.x] = q;
  workgroupBarrier();
  for (var st = 32u; st > 0u; st >>= 1u) {
    if (l.x < st) { red[l.x] += red[l.x + st]; }
    workgroupBarrier();
  }
  let r = inverseSqrt(red[0] / f32(d) + 1e-3);
  if (valid) {
    for (var i = l.x; i < d; i += 64u) {
      var v = (x[base + i] - mean) * r * lw[i] + lb[i];
      if (p.a.z != 0u) { v = max(v, 0.0); }
      x[base + i] = v;
    }
  }
}
"#;

/// `y += x` elementwise. a = (n).
pub(crate) const ADD: &str = r#"
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let i = gid.x + gid.y * nw.x * 256u;
  if (i >= p.a.x) { return; }
  y[i] += x[i];
}
"#;

/// Neighbour gather: `y[e] = idx[e] ≥ 0 ? x[idx[e]] : 0` over rows of `d`. a = (rows, d).
pub(crate) const GATHER: &str = r#"
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> idx: array<i32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let i = gid.x + gid.y * nw.x * 256u;
  let d = p.a.y;
  if (i >= p.a.x * d) { return; }
  let e = i / d; let ch = i % d;
  let s = idx[e];
  var v = 0.0;
  if (s >= 0) { v = x[u32(s) * d + ch]; }
  y[i] = v;
}
"#;

/// SoftAgg reduction: per group and channel, the max-shifted softmax of the logits over the
/// group's edges and the weighted sum of the values. `gf` rows are `[logits (d) | values (d)]`;
/// `order` lists the edges group by group and `start[g]..start[g+1]` are group g's.
/// a = (groups, d).
pub(crate) const SOFTAGG: &str = r#"
@group(0) @binding(1) var<storage, read> gf: array<f32>;
@group(0) @binding(2) var<storage, read> order: array<u32>;
@group(0) @binding(3) var<storage, read> start: array<u32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let i = gid.x + gid.y * nw.x * 64u;
  let d = p.a.y;
  if (i >= p.a.x * d) { return; }
  let gi = i / d; let ch = i % d;
  let s0 = start[gi]; let s1 = start[gi + 1u];
  var mx = -3.4e38;
  for (var t = s0; t < s1; t++) { mx = max(mx, gf[order[t] * 2u * d + ch]); }
  var den = 0.0;
  var acc = 0.0;
  for (var t = s0; t < s1; t++) {
    let row = order[t] * 2u * d;
    let e = exp(gf[row + ch] - mx);
    den += e;
    acc = fma(e, gf[row + d + ch], acc);
  }
  y[i] = acc / den;
}
"#;

/// Broadcast back: `net[e] += gh[group_of[e]]`. a = (rows, d).
pub(crate) const SCATTER: &str = r#"
@group(0) @binding(1) var<storage, read> gh: array<f32>;
@group(0) @binding(2) var<storage, read> group_of: array<u32>;
@group(0) @binding(3) var<storage, read_write> net: array<f32>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let i = gid.x + gid.y * nw.x * 256u;
  let d = p.a.y;
  if (i >= p.a.x * d) { return; }
  let e = i / d; let ch = i % d;
  net[i] += gh[group_of[e] * d + ch];
}
"#;

/// GatedResidual, first half: `r = ReLU(res0)` from rows `[gate (d) | res0 (d)]`. a = (rows, d).
pub(crate) const GATE_PREP: &str = r#"
@group(0) @binding(1) var<storage, read> gr: array<f32>;
@group(0) @binding(2) var<storage, read_write> r: array<f32>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let i = gid.x + gid.y * nw.x * 256u;
  let d = p.a.y;
  if (i >= p.a.x * d) { return; }
  let e = i / d; let ch = i % d;
  r[i] = max(gr[e * 2u * d + d + ch], 0.0);
}
"#;

/// GatedResidual, second half: `net += res / (1 + exp(−gate))`. a = (rows, d).
pub(crate) const GATE_COMBINE: &str = r#"
@group(0) @binding(1) var<storage, read> gr: array<f32>;
@group(0) @binding(2) var<storage, read> res: array<f32>;
@group(0) @binding(3) var<storage, read_write> net: array<f32>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let i = gid.x + gid.y * nw.x * 256u;
  let d = p.a.y;
  if (i >= p.a.x * d) { return; }
  let e = i / d; let ch = i % d;
  net[i] += res[i] / (1.0 + exp(-gr[e * 2u * d + ch]));
}
"#;

/// Heads on ReLU(net): `out[e] = (dx, dy, σ(wx), σ(wy))` with weights `[4][d]` (d.1 rows then w.1
/// rows) and bias `[4]`. a = (rows, d).
pub(crate) const HEADS: &str = r#"
@group(0) @binding(1) var<storage, read> net: array<f32>;
@group(0) @binding(2) var<storage, read> hw: array<f32>;
@group(0) @binding(3) var<storage, read> hb: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
  let i = gid.x + gid.y * nw.x * 64u;
  let d = p.a.y;
  if (i >= p.a.x * 4u) { return; }
  let e = i / 4u; let o = i % 4u;
  var a = hb[o];
  for (var k = 0u; k < d; k++) { a = fma(max(net[e * d + k], 0.0), hw[o * d + k], a); }
  if (o >= 2u) { a = 1.0 / (1.0 + exp(-a)); }
  out[i] = a;
}
"#;
