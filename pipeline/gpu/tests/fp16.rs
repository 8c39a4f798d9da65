//! The fp16 correlation data of the GPU backend (`Precision::Fp16`: the ring's pyramid levels
//! and the patch store in binary16, products and sums in f32) against the CPU backend's fp32
//! correlation, on the network fixtures (tests/data/net, 16 channels) and on random official-size
//! data (128 channels).
//!
//! Tolerance, derived per output value. Rounding to binary16 (11-bit significand, nearest) moves
//! a value by at most u·|x|, u = 2⁻¹¹ ≈ 4.9e-4. With F = |fmap| and G = the bilinear patches of F:
//! * level 1 is the rounded fmap: |Δf| ≤ u·F;
//! * level 2 averages rounded level-1 values and is rounded again: |Δf| ≤ 2u·(pool of F);
//! * a patch blends rounded level-1 values (convex weights) and is rounded again: |Δg| ≤ 2u·G.
//!
//! So each product moves by at most |Δg|·|f| + |g|·|Δf| ≤ 4u·G·F (level 2; 3u on level 1), a
//! tap Σ_c g_c f_c by at most 4u·Σ_c G_c F_c, and the bilinear blend of taps (convex weights,
//! the same f32 arithmetic on both sides) keeps that bound. Hence per value
//! `|corr16 − corr_cpu| ≤ 4u·A + C·2⁻²³·A`, where `A` is the CPU correlation of the absolute
//! values (|patches| against the pyramids of |fmap|) and the second term covers the f32 sums of
//! C products in either backend. Where the channels cancel (|corr| ≪ A) the relative error of a
//! value can be larger than 4u; the bound is on the absolute error, scaled per value.
//!
//! They skip, with a message, when the machine has no adapter or its adapter lacks `shader-f16`
//! (lavapipe, which CI runs, offers it).

use std::collections::BTreeMap;

use pipeline::net::{
    CORR_FEATURES, CorrPyramid, DevoNet, FrameFeatures, NetDims, StateDict, Tensor, correlation,
    correlation_r0, f16_to_f32, f32_to_f16, patchify,
};
use pipeline_gpu::bench::BenchInputs;
use pipeline_gpu::{GpuConfig, GpuEngine, GpuError, Precision, probe_adapter, voxel_f16_range};

#[path = "../../../tests/common/net_fixtures.rs"]
#[allow(dead_code)] // check_rel: this file checks a per-value bound instead
mod net_fixtures;
use net_fixtures::{data, io};

/// binary16 unit roundoff (nearest rounding): 2⁻¹¹.
const U: f64 = 1.0 / 2048.0;

fn small_cfg() -> GpuConfig {
    GpuConfig {
        height: 64,
        width: 96,
        ring: 2,
        max_patches: 32,
        max_new_patches: 16,
        max_edges: 16,
    }
}

/// Whether the fp16 tests can run here (else a message saying why not).
fn f16_adapter() -> bool {
    match probe_adapter() {
        Err(e) => {
            eprintln!("no Vulkan/Metal/DX12 adapter on this machine, fp16 tests skipped: {e}");
            false
        }
        Ok(a) if !a.shader_f16 => {
            eprintln!(
                "the adapter {} does not offer shader-f16, fp16 tests skipped",
                a.name
            );
            false
        }
        Ok(a) => {
            eprintln!("adapter: {a:?}");
            true
        }
    }
}

fn engine(sd: &StateDict, cfg: GpuConfig, p: Precision) -> GpuEngine {
    let g = GpuEngine::with_precision(sd, cfg, p).unwrap_or_else(|e| panic!("{p} engine: {e}"));
    assert_eq!(
        g.corr_precision(),
        p,
        "the engine runs the precision asked for"
    );
    g
}

/// Asserts `|a − b| ≤ (4u + C·2⁻²³)·abs` per value; prints and returns the largest ratio of the
/// error to its bound and the max-relative metric `max|a − b| / max|b|`.
fn check_bound(what: &str, a: &[f32], b: &[f32], abs: &[f32], c: usize) -> (f64, f64) {
    assert_eq!(a.len(), b.len(), "{what}: length");
    assert_eq!(a.len(), abs.len(), "{what}: length");
    let k = 4.0 * U + c as f64 * 2f64.powi(-23);
    let scale = b.iter().fold(1e-30f64, |m, &v| m.max(v.abs() as f64));
    let (mut worst, mut err) = (0.0f64, 0.0f64);
    for (i, ((&x, &y), &s)) in a.iter().zip(b).zip(abs).enumerate() {
        let d = (x as f64 - y as f64).abs();
        let bound = k * s as f64 + 1e-30;
        assert!(
            d <= bound,
            "{what}[{i}]: fp16 {x} vs cpu {y}: error {d:.3e} > bound {bound:.3e}"
        );
        worst = worst.max(d / bound);
        err = err.max(d);
    }
    let rel = err / scale;
    eprintln!(
        "fp16 {what}: max abs err {err:.3e}, relative {rel:.3e}, worst error/bound {worst:.3}"
    );
    (worst, rel)
}

fn abs(v: &[f32]) -> Vec<f32> {
    v.iter().map(|x| x.abs()).collect()
}

fn pyramid(fmap: &[f32], c: usize, h: usize, w: usize) -> CorrPyramid {
    let mut p = CorrPyramid::new(c, h, w);
    p.build(fmap);
    p
}

fn centres(t: &BTreeMap<String, Tensor>, key: &str) -> Vec<[f32; 2]> {
    t[key].data.chunks(2).map(|p| [p[0], p[1]]).collect()
}

/// Every value of `v` is a binary16 value (normal range: the low 13 significand bits of the f32
/// are zero; below 2⁻¹⁴ binary16 has fewer bits still), and some are not representable in the
/// fp32 data they came from (else the check says nothing).
fn assert_binary16(what: &str, v: &[f32]) {
    for (i, &x) in v.iter().enumerate() {
        assert!(
            x.to_bits() & 0x1fff == 0,
            "{what}[{i}] = {x} is not a binary16 value: the store is not fp16"
        );
    }
}

#[test]
fn fp16_correlation_on_fixtures_is_within_the_derived_bound_of_cpu() {
    if !f16_adapter() {
        return;
    }
    let sd = StateDict::from_bytes(&data("small_checkpoint.pth")).unwrap();
    let t = io("small_io.safetensors");
    let (c, h, w) = (16, 16, 24);
    let mut g = engine(&sd, small_cfg(), Precision::Fp16);
    g.load_fmap(0, &t["fmap"].data).unwrap();
    g.load_fmap(1, &t["fmap2"].data).unwrap();
    g.load_imap(&t["imap"].data).unwrap();
    let cs = centres(&t, "centres");
    let m = cs.len();
    let mut ip = vec![0.0; m * 32];
    g.patchify(0, &cs, 0, &mut ip).unwrap();

    // The patch store holds binary16 values within 2u·|patches of |fmap|| of the CPU's.
    let mut gp = vec![0.0; m * 9 * c];
    g.read_patches(0, &mut gp).unwrap();
    assert_binary16("patch store", &gp);
    let mut gmap = vec![0.0; m * 9 * c];
    patchify(&t["fmap"].data, c, h, w, &cs, 1, true, &mut gmap);
    let mut gabs = vec![0.0; m * 9 * c];
    patchify(&abs(&t["fmap"].data), c, h, w, &cs, 1, true, &mut gabs);
    for (i, ((&x, &y), &s)) in gp.iter().zip(&gmap).zip(&gabs).enumerate() {
        let d = (x - y).abs() as f64;
        assert!(
            d <= 2.0 * U * s as f64 + 1e-30,
            "patch value {i}: {x} vs {y}"
        );
    }
    assert!(gp != gmap, "fp16 patches equal the fp32 ones exactly");
    // Context patches stay fp32 (bit-for-bit the fp32 engine's).
    let mut g32 = engine(&sd, small_cfg(), Precision::Fp32);
    g32.load_imap(&t["imap"].data).unwrap();
    g32.load_fmap(0, &t["fmap"].data).unwrap();
    let mut ip32 = vec![0.0; m * 32];
    g32.patchify(0, &cs, 0, &mut ip32).unwrap();
    assert_eq!(ip, ip32, "context patches are fp32 in both precisions");

    let pyr = [
        pyramid(&t["fmap"].data, c, h, w),
        pyramid(&t["fmap2"].data, c, h, w),
    ];
    let pabs = [
        pyramid(&abs(&t["fmap"].data), c, h, w),
        pyramid(&abs(&t["fmap2"].data), c, h, w),
    ];
    let edges = net_fixtures::corr_edges(&t);
    let e = edges.len();
    let coords = &t["coords"].data;

    let mut out = vec![0.0; e * CORR_FEATURES];
    g.correlation(&edges, coords, &mut out).unwrap();
    let mut cpu = vec![0.0; e * CORR_FEATURES];
    correlation(&gmap, &[&pyr[0], &pyr[1]], &edges, coords, &mut cpu);
    let mut a = vec![0.0; e * CORR_FEATURES];
    correlation(&gabs, &[&pabs[0], &pabs[1]], &edges, coords, &mut a);
    let (_, rel) = check_bound("correlation r=3", &out, &cpu, &a, c);
    assert!(
        rel > 0.0,
        "fp16 correlation equals the fp32 CPU one exactly"
    );

    let mut r0 = vec![0.0; e * 9];
    g.correlation_r0(&edges, coords, &mut r0).unwrap();
    let mut cr0 = vec![0.0; e * 9];
    correlation_r0(&gmap, &[&pyr[0], &pyr[1]], &edges, coords, &mut cr0);
    let mut a0 = vec![0.0; e * 9];
    correlation_r0(&gabs, &[&pabs[0], &pabs[1]], &edges, coords, &mut a0);
    check_bound("correlation r=0", &r0, &cr0, &a0, c);

    // Non-finite coordinates still give zeros, as on the CPU.
    let mut bad = coords[..18].to_vec();
    bad[0] = f32::NAN;
    bad[9 + 4] = f32::INFINITY;
    let mut o1 = vec![0.0; CORR_FEATURES];
    let mut o2 = vec![0.0; CORR_FEATURES];
    let mut oa = vec![0.0; CORR_FEATURES];
    g.correlation(&edges[..1], &bad, &mut o1).unwrap();
    correlation(&gmap, &[&pyr[0], &pyr[1]], &edges[..1], &bad, &mut o2);
    correlation(&gabs, &[&pabs[0], &pabs[1]], &edges[..1], &bad, &mut oa);
    check_bound("correlation, non-finite coords", &o1, &o2, &oa, c);
}

#[test]
fn fp16_correlation_at_official_width_is_within_the_derived_bound_of_cpu() {
    if !f16_adapter() {
        return;
    }
    // Random official-size weights (128 correlation channels), random maps and patches.
    let dims = NetDims::OFFICIAL;
    let sd = StateDict::random(dims, 7);
    let net = DevoNet::from_state_dict(&sd).unwrap();
    let (h, w, edges_n, ring, patches) = (64, 96, 48, 3, 8);
    let inputs = BenchInputs::random(&net, h, w, edges_n, ring, patches, 11).unwrap();
    let cfg = GpuConfig {
        height: h,
        width: w,
        ring,
        max_patches: ring * patches,
        max_new_patches: patches,
        max_edges: edges_n,
    };
    let mut g = engine(&sd, cfg, Precision::Fp16);
    inputs.load_into(&mut g).unwrap();
    let c = dims.dim_fnet;
    let (fh, fw) = g.feature_size();
    let refs: Vec<&CorrPyramid> = inputs.pyramids.iter().collect();
    let pabs: Vec<CorrPyramid> = inputs
        .fmaps
        .iter()
        .map(|f| pyramid(&abs(f), c, fh, fw))
        .collect();
    let arefs: Vec<&CorrPyramid> = pabs.iter().collect();
    let gabs = abs(&inputs.gmap);
    let mut out = vec![0.0; edges_n * CORR_FEATURES];
    g.correlation(&inputs.edges, &inputs.coords, &mut out)
        .unwrap();
    let mut cpu = vec![0.0; edges_n * CORR_FEATURES];
    correlation(&inputs.gmap, &refs, &inputs.edges, &inputs.coords, &mut cpu);
    let mut a = vec![0.0; edges_n * CORR_FEATURES];
    correlation(&gabs, &arefs, &inputs.edges, &inputs.coords, &mut a);
    check_bound("official-width correlation r=3", &out, &cpu, &a, c);
    let mut r0 = vec![0.0; edges_n * 9];
    g.correlation_r0(&inputs.edges, &inputs.coords, &mut r0)
        .unwrap();
    let mut cr0 = vec![0.0; edges_n * 9];
    correlation_r0(&inputs.gmap, &refs, &inputs.edges, &inputs.coords, &mut cr0);
    let mut a0 = vec![0.0; edges_n * 9];
    correlation_r0(&gabs, &arefs, &inputs.edges, &inputs.coords, &mut a0);
    check_bound("official-width correlation r=0", &r0, &cr0, &a0, c);
    // Loaded patches went through the host's binary16 rounding.
    let mut back = vec![0.0; inputs.gmap.len()];
    g.read_patches(0, &mut back).unwrap();
    assert_binary16("loaded patch store", &back);
}

#[test]
fn precision_choice_is_reported_and_halves_the_correlation_bytes() {
    if probe_adapter().is_err() {
        eprintln!("no Vulkan/Metal/DX12 adapter on this machine, precision test skipped");
        return;
    }
    let sd = StateDict::from_bytes(&data("small_checkpoint.pth")).unwrap();
    let offered = probe_adapter().unwrap().shader_f16;
    let g32 = engine(&sd, small_cfg(), Precision::Fp32);
    let auto = GpuEngine::with_precision(&sd, small_cfg(), Precision::Auto).unwrap();
    let want = if offered {
        Precision::Fp16
    } else {
        Precision::Fp32
    };
    assert_eq!(auto.corr_precision(), want, "auto follows shader-f16");
    if offered {
        let g16 = engine(&sd, small_cfg(), Precision::Fp16);
        // 2 ring slots × (16·24 + 4·6 pixels) × 16 channels + 32 patches × 9 × 16 channels
        // = 17,664 values: 4 bytes each in fp32, 2 in fp16.
        assert_eq!(g32.corr_bytes(), 17_664 * 4);
        assert_eq!(g16.corr_bytes(), 17_664 * 2);
        eprintln!(
            "correlation data: fp32 {} bytes, fp16 {} bytes",
            g32.corr_bytes(),
            g16.corr_bytes()
        );
    } else {
        eprintln!("the adapter lacks shader-f16: fp16 must be a clear error");
        match GpuEngine::with_precision(&sd, small_cfg(), Precision::Fp16) {
            Err(GpuError::Config(m)) => assert!(m.contains("shader-f16"), "{m}"),
            Err(e) => panic!("unexpected error {e}"),
            Ok(_) => panic!("fp16 engine on an adapter without shader-f16"),
        }
    }
    // The option's text form.
    assert_eq!("fp16".parse::<Precision>(), Ok(Precision::Fp16));
    assert_eq!("auto".parse::<Precision>(), Ok(Precision::Auto));
    assert!("half".parse::<Precision>().unwrap_err().contains("fp32"));
}

/// The fp16 voxel grid (`Precision::Fp16` also stores the encoders' input in binary16): the
/// stored value of each voxel is its saturated, nearest-rounded binary16 value, within the
/// rounding bound `|v16 − v| ≤ u·|v| + 2⁻²⁵` (the second term: binary16's subnormal spacing
/// 2⁻²⁴, halved), and nothing else changes: the fp16 engine's encoder outputs (fmap, imap,
/// scores) are bit for bit the fp32 engine's on the host-rounded grid, so the convolutions widen
/// exactly and accumulate in f32. The upload is exactly half the bytes.
#[test]
fn fp16_voxel_grid_is_the_rounded_grid_and_halves_the_upload() {
    if !f16_adapter() {
        return;
    }
    let sd = StateDict::from_bytes(&data("small_checkpoint.pth")).unwrap();
    let cfg = small_cfg();
    let t = io("small_io.safetensors");
    let mut v = t["voxels"].data.clone();
    // Values the conversion must handle: saturation, binary16 subnormals, a negative zero.
    v[7] = 1.0e5;
    v[8] = -7.0e4;
    v[9] = 3.0e-6;
    v[10] = -2.0e-8;
    v[11] = -0.0;
    let rounded: Vec<f32> = v
        .iter()
        .map(|&x| f16_to_f32(f32_to_f16(voxel_f16_range(x))))
        .collect();
    for (&x, &r) in v.iter().zip(&rounded) {
        let x = voxel_f16_range(x) as f64;
        let bound = U * x.abs() + 2f64.powi(-25);
        assert!(
            (r as f64 - x).abs() <= bound,
            "voxel {x} stored as {r}, past the rounding bound {bound}"
        );
    }
    assert_eq!(rounded[7], 65_504.0, "saturated, not infinite");
    let mut g16 = engine(&sd, cfg, Precision::Fp16);
    let mut g32 = engine(&sd, cfg, Precision::Fp32);
    let mut scores = Vec::new();
    let t0 = g16.traffic();
    g16.encode_frame(&v, false, 0, &mut scores).unwrap();
    let up16 = g16.traffic().since(t0).up_bytes;
    let t0 = g32.traffic();
    g32.encode_frame(&rounded, false, 0, &mut scores).unwrap();
    let up32 = g32.traffic().since(t0).up_bytes;
    assert_eq!(
        up32,
        (4 * v.len()) as u64,
        "fp32: the grid is the only upload"
    );
    assert_eq!(up16, (2 * v.len()) as u64, "fp16: half the bytes");
    let (mut f16o, mut f32o) = (FrameFeatures::default(), FrameFeatures::default());
    let (h, w) = (cfg.height, cfg.width);
    g16.encode(&v, h, w, true, &mut f16o).unwrap();
    g32.encode(&rounded, h, w, true, &mut f32o).unwrap();
    let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&f16o.fmap), bits(&f32o.fmap), "fmap, bit for bit");
    assert_eq!(bits(&f16o.imap), bits(&f32o.imap), "imap, bit for bit");
    assert_eq!(
        bits(&f16o.scores),
        bits(&f32o.scores),
        "scores, bit for bit"
    );
    // What the rounding does to the features (informative: the encoders' sensitivity to their
    // input, not a bound): both engines on the fixture's grid as given (no outliers).
    let orig = &t["voxels"].data;
    let mut exact = FrameFeatures::default();
    g16.encode(orig, h, w, true, &mut f16o).unwrap();
    g32.encode(orig, h, w, true, &mut exact).unwrap();
    for (name, a, b) in [
        ("fmap", &f16o.fmap, &exact.fmap),
        ("imap", &f16o.imap, &exact.imap),
        ("scores", &f16o.scores, &exact.scores),
    ] {
        let scale = b.iter().fold(0f32, |m, x| m.max(x.abs())) as f64;
        let err = a
            .iter()
            .zip(b.iter())
            .fold(0f64, |m, (x, y)| m.max((*x as f64 - *y as f64).abs()));
        eprintln!(
            "fp16 voxels: {name} max |Δ| / max |fp32| = {:.2e}",
            err / scale
        );
    }
}
