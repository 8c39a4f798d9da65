//! Parity of the GPU backend with the CPU backend (`pipeline::net`) and with the PyTorch
//! reference outputs in tests/data/net (training/make_fixtures.py), per kernel family and for
//! whole encoder and update calls. Metric: `max|gpu − ref| / max|ref|` ≤ 1e-3 (fp32).
//!
//! They run on any Vulkan/Metal/DX12 adapter (CI installs Mesa's software Vulkan, lavapipe) and
//! skip with a message only when the machine has no adapter at all.

use std::collections::BTreeMap;

use pipeline::net::{
    CORR_FEATURES, CorrEdge, CorrPyramid, DevoNet, Edges, FrameFeatures, FrameScratch, StateDict,
    Tensor, Threads, UpdateOut, UpdateScratch, correlation, correlation_r0, patchify,
};
use pipeline_gpu::{Backend, GpuConfig, GpuEngine, GpuError, choose};

const TOL: f64 = 1e-3;

#[path = "../../../tests/common/net_fixtures.rs"]
mod net_fixtures;
use net_fixtures::{data, io};

/// `max|a − b| / max|b|`, asserting it is within `TOL`; returns it for the report.
fn check(what: &str, a: &[f32], b: &[f32]) -> f64 {
    net_fixtures::check_rel("gpu parity", what, a, b, TOL)
}

fn small_cfg() -> GpuConfig {
    GpuConfig {
        height: 64,
        width: 96,
        ring: 2,
        max_patches: 32,
        max_new_patches: 16,
        max_edges: 4,
    }
}

/// The engine, or `None` (with a message) when the machine has no GPU adapter at all.
fn engine(sd: &StateDict, cfg: GpuConfig) -> Option<GpuEngine> {
    match GpuEngine::new(sd, cfg) {
        Ok(e) => {
            eprintln!("adapter: {:?}", e.adapter());
            Some(e)
        }
        Err(GpuError::NoAdapter(why)) => {
            eprintln!("no Vulkan/Metal/DX12 adapter on this machine, GPU parity skipped: {why}");
            None
        }
        Err(e) => panic!("GPU engine failed: {e}"),
    }
}

fn small_sd() -> StateDict {
    StateDict::from_bytes(&data("small_checkpoint.pth")).unwrap()
}

#[test]
fn small_encoders_and_scorer_match_cpu_and_reference() {
    let sd = small_sd();
    let Some(mut g) = engine(&sd, small_cfg()) else {
        return;
    };
    let t = io("small_io.safetensors");
    let cpu = DevoNet::from_state_dict(&sd).unwrap();
    let mut c = FrameFeatures::default();
    cpu.encode(
        &t["voxels"].data,
        64,
        96,
        true,
        &mut FrameScratch::new(Threads::Single),
        &mut c,
    )
    .unwrap();
    let mut out = FrameFeatures::default();
    g.encode(&t["voxels"].data, 64, 96, true, &mut out).unwrap();
    assert_eq!((out.h, out.w, out.sh, out.sw), (16, 24, 14, 22));
    check("small fnet/4 vs cpu", &out.fmap, &c.fmap);
    check("small inet/4 vs cpu", &out.imap, &c.imap);
    check("small scorer vs cpu", &out.scores, &c.scores);
    check("small fnet/4 vs torch", &out.fmap, &t["fmap"].data);
    check("small inet/4 vs torch", &out.imap, &t["imap"].data);
    check("small scorer vs torch", &out.scores, &t["scores"].data);
    // The right camera: fnet only; the same fmap.
    let mut r = FrameFeatures::default();
    g.encode(&t["voxels"].data, 64, 96, false, &mut r).unwrap();
    assert!(r.imap.is_empty() && r.scores.is_empty());
    assert_eq!(r.fmap, out.fmap, "fnet is deterministic");
    // Wrong sizes are errors, not panics.
    assert!(
        g.encode(&t["voxels"].data[1..], 64, 96, true, &mut r)
            .is_err()
    );
    assert!(g.encode(&t["voxels"].data, 96, 64, true, &mut r).is_err());
    let mut s = Vec::new();
    assert!(
        g.encode_frame(&t["voxels"].data, true, 2, &mut s).is_err(),
        "slot past the ring"
    );
}

#[test]
fn full_size_encoders_match_cpu_and_reference() {
    let mut sd = StateDict::from_bytes(&data("full_encoders_fp16.safetensors")).unwrap();
    add_zero_update(&mut sd, 384);
    let cfg = GpuConfig {
        height: 32,
        width: 128,
        ..small_cfg()
    };
    let Some(mut g) = engine(&sd, cfg) else {
        return;
    };
    let t = io("full_encoders_io.safetensors");
    let cpu = DevoNet::from_state_dict(&sd).unwrap();
    let mut c = FrameFeatures::default();
    cpu.encode(
        &t["voxels"].data,
        32,
        128,
        true,
        &mut FrameScratch::new(Threads::All),
        &mut c,
    )
    .unwrap();
    let mut out = FrameFeatures::default();
    g.encode(&t["voxels"].data, 32, 128, true, &mut out)
        .unwrap();
    check("full fnet/4 vs cpu", &out.fmap, &c.fmap);
    check("full inet/4 vs cpu", &out.imap, &c.imap);
    check("full scorer vs cpu", &out.scores, &c.scores);
    check("full fnet/4 vs torch", &out.fmap, &t["fmap"].data);
    check("full inet/4 vs torch", &out.imap, &t["imap"].data);
    check("full scorer vs torch", &out.scores, &t["scores"].data);
}

fn centres(t: &BTreeMap<String, Tensor>, key: &str) -> Vec<[f32; 2]> {
    t[key].data.chunks(2).map(|p| [p[0], p[1]]).collect()
}

/// `[M][c][3][3]` → `[M][3][3][c]`.
fn to_channel_last(x: &[f32], m: usize, c: usize) -> Vec<f32> {
    let mut y = vec![0.0; x.len()];
    for p in 0..m {
        for ch in 0..c {
            for k in 0..9 {
                y[(p * 9 + k) * c + ch] = x[(p * c + ch) * 9 + k];
            }
        }
    }
    y
}

#[test]
fn patchify_matches_cpu_and_reference() {
    let sd = small_sd();
    let Some(mut g) = engine(&sd, small_cfg()) else {
        return;
    };
    let t = io("small_io.safetensors");
    let (c, h, w) = (16, 16, 24);
    g.load_fmap(1, &t["fmap"].data).unwrap();
    g.load_imap(&t["imap"].data).unwrap();
    for (key, reference) in [("centres", "gmap"), ("centres_frac", "gmap_frac")] {
        let cs = centres(&t, key);
        let m = cs.len();
        let mut ip = vec![0.0; m * 32];
        g.patchify(1, &cs, 16, &mut ip).unwrap();
        let mut gp = vec![0.0; m * 9 * c];
        g.read_patches(16, &mut gp).unwrap();
        let mut cpu = vec![0.0; m * 9 * c];
        patchify(&t["fmap"].data, c, h, w, &cs, 1, true, &mut cpu);
        check(&format!("patchify {key} vs cpu"), &gp, &cpu);
        check(
            &format!("patchify {key} vs torch"),
            &gp,
            &to_channel_last(&t[reference].data, m, c),
        );
        let mut ci = vec![0.0; m * 32];
        patchify(&t["imap"].data, 32, h, w, &cs, 0, false, &mut ci);
        check(&format!("context patches {key} vs cpu"), &ip, &ci);
        if key == "centres" {
            check("context patches vs torch", &ip, &t["ipatch"].data);
        }
    }
    // Past the store, or the wrong output size: errors.
    let cs = centres(&t, "centres");
    assert!(g.patchify(1, &cs, 20, &mut vec![0.0; 16 * 32]).is_err());
    assert!(g.patchify(1, &cs, 0, &mut [0.0; 3]).is_err());
}

struct CorrSetup {
    edges: Vec<CorrEdge>,
    gmap: Vec<f32>,
    pyr: [CorrPyramid; 2],
}

fn corr_setup(g: &mut GpuEngine, t: &BTreeMap<String, Tensor>) -> CorrSetup {
    let (c, h, w) = (16, 16, 24);
    g.load_fmap(0, &t["fmap"].data).unwrap();
    g.load_fmap(1, &t["fmap2"].data).unwrap();
    g.load_imap(&t["imap"].data).unwrap();
    let cs = centres(t, "centres");
    let mut ip = vec![0.0; cs.len() * 32];
    g.patchify(0, &cs, 0, &mut ip).unwrap();
    let mut gmap = vec![0.0; cs.len() * 9 * c];
    patchify(&t["fmap"].data, c, h, w, &cs, 1, true, &mut gmap);
    let mut p0 = CorrPyramid::new(c, h, w);
    p0.build(&t["fmap"].data);
    let mut p1 = CorrPyramid::new(c, h, w);
    p1.build(&t["fmap2"].data);
    let edges = net_fixtures::corr_edges(t);
    CorrSetup {
        edges,
        gmap,
        pyr: [p0, p1],
    }
}

#[test]
fn correlation_radius_3_and_0_match_cpu_and_reference() {
    let sd = small_sd();
    let Some(mut g) = engine(&sd, small_cfg()) else {
        return;
    };
    let t = io("small_io.safetensors");
    let s = corr_setup(&mut g, &t);
    let e = s.edges.len();
    let coords = &t["coords"].data;
    let mut out = vec![0.0; e * CORR_FEATURES];
    // 12 edges with room for 4: the buffers grow once.
    g.correlation(&s.edges, coords, &mut out).unwrap();
    let mut cpu = vec![0.0; e * CORR_FEATURES];
    correlation(&s.gmap, &[&s.pyr[0], &s.pyr[1]], &s.edges, coords, &mut cpu);
    check("correlation r=3 vs cpu", &out, &cpu);
    check("correlation r=3 vs torch", &out, &t["corr"].data);
    let mut r0 = vec![0.0; e * 9];
    g.correlation_r0(&s.edges, coords, &mut r0).unwrap();
    let mut cr0 = vec![0.0; e * 9];
    correlation_r0(&s.gmap, &[&s.pyr[0], &s.pyr[1]], &s.edges, coords, &mut cr0);
    check("correlation r=0 vs cpu", &r0, &cr0);
    check("correlation r=0 vs torch", &r0, &t["corr_r0"].data);
    // The stereo scores' read-back: only each row's centre, the same bits.
    let mut centres = vec![0.0; e];
    g.correlation_r0_centres(&s.edges, coords, &mut centres)
        .unwrap();
    let want: Vec<f32> = r0.chunks_exact(9).map(|r| r[4]).collect();
    assert_eq!(centres, want, "r=0 centres");
    // Non-finite and far-away coordinates give zeros on both backends.
    let mut bad = coords[..18].to_vec();
    bad[0] = f32::NAN;
    bad[9 + 4] = f32::INFINITY;
    bad[5] = 1e30;
    let mut o1 = vec![0.0; CORR_FEATURES];
    let mut o2 = vec![0.0; CORR_FEATURES];
    g.correlation(&s.edges[..1], &bad, &mut o1).unwrap();
    correlation(
        &s.gmap,
        &[&s.pyr[0], &s.pyr[1]],
        &s.edges[..1],
        &bad,
        &mut o2,
    );
    check("correlation with non-finite coords vs cpu", &o1, &o2);
    // Bad edges are errors.
    let far = [CorrEdge {
        patch: 999,
        frame: 0,
    }];
    assert!(g.correlation(&far, &coords[..18], &mut o1).is_err());
    assert!(
        g.correlation(&s.edges[..1], &coords[..17], &mut o1)
            .is_err()
    );
}

#[test]
fn one_update_step_matches_cpu_and_reference() {
    let sd = small_sd();
    let Some(mut g) = engine(&sd, small_cfg()) else {
        return;
    };
    let t = io("small_io.safetensors");
    let to_i = |k: &str| t[k].data.iter().map(|&v| v as i64).collect::<Vec<_>>();
    let (ii, jj, kk) = (to_i("ii"), to_i("jj"), to_i("kk"));
    let e = kk.len();
    let edges = Edges {
        ii: &ii,
        jj: &jj,
        kk: &kk,
    };
    let cpu = DevoNet::from_state_dict(&sd).unwrap();
    let mut hc = t["net"].data.clone();
    let (mut dc, mut wc) = (vec![0.0; 2 * e], vec![0.0; 2 * e]);
    cpu.update()
        .forward(
            &mut hc,
            &t["inp"].data,
            &t["corr"].data,
            edges,
            UpdateOut {
                delta: &mut dc,
                weight: &mut wc,
            },
            &mut UpdateScratch::new(e, 32, Threads::Single),
        )
        .unwrap();
    let mut hg = t["net"].data.clone();
    let (mut dg, mut wg) = (vec![0.0; 2 * e], vec![0.0; 2 * e]);
    g.update(
        &mut hg,
        &t["inp"].data,
        &t["corr"].data,
        edges,
        &mut dg,
        &mut wg,
    )
    .unwrap();
    check("update net vs cpu", &hg, &hc);
    check("update delta vs cpu", &dg, &dc);
    check("update weight vs cpu", &wg, &wc);
    check("update net vs torch", &hg, &t["net_out"].data);
    check("update delta vs torch", &dg, &t["delta"].data);
    check("update weight vs torch", &wg, &t["weight"].data);
    // Correlation and update in one submission, the correlation never leaving the device.
    let s = corr_setup(&mut g, &t);
    let mut h2 = t["net"].data.clone();
    let (mut d2, mut w2) = (vec![0.0; 2 * e], vec![0.0; 2 * e]);
    g.correlate_and_update(
        &mut h2,
        &t["inp"].data,
        &s.edges,
        &t["coords"].data,
        edges,
        &mut d2,
        &mut w2,
    )
    .unwrap();
    check("correlate+update net vs torch", &h2, &t["net_out"].data);
    check("correlate+update delta vs torch", &d2, &t["delta"].data);
    check("correlate+update weight vs torch", &w2, &t["weight"].data);
    // A second call on the same buffers gives the same result; a wrong length is an error.
    let mut h3 = t["net"].data.clone();
    g.update(
        &mut h3,
        &t["inp"].data,
        &t["corr"].data,
        edges,
        &mut dg,
        &mut wg,
    )
    .unwrap();
    assert_eq!(h3, hg);
    assert!(
        g.update(
            &mut h3[1..],
            &t["inp"].data,
            &t["corr"].data,
            edges,
            &mut dg,
            &mut wg
        )
        .is_err()
    );
}

#[test]
fn backend_choice_follows_the_flag() {
    let sd = small_sd();
    assert_eq!("auto".parse::<Backend>(), Ok(Backend::Auto));
    assert_eq!("gpu".parse::<Backend>(), Ok(Backend::Gpu));
    assert!("cuda".parse::<Backend>().is_err());
    let c = choose(Backend::Cpu, &sd, small_cfg()).unwrap();
    assert!(c.gpu.is_none());
    // Auto never fails: a GPU when there is one, else the CPU with the reason.
    let a = choose(Backend::Auto, &sd, small_cfg()).unwrap();
    eprintln!("{}", a.note);
    match choose(Backend::Gpu, &sd, small_cfg()) {
        Ok(c) => {
            let g = c.gpu.expect("--backend gpu gives the GPU");
            // Auto takes hardware adapters only (a software one is slower than the CPU).
            assert_eq!(
                a.gpu.is_some(),
                g.adapter().device_type != "Cpu",
                "{}",
                a.note
            );
        }
        Err(e) => {
            assert!(a.gpu.is_none());
            eprintln!("no GPU: {e}");
        }
    }
    // Too small an input is an error naming the size, on any machine.
    let tiny = GpuConfig {
        height: 8,
        width: 8,
        ..small_cfg()
    };
    assert!(matches!(GpuEngine::new(&sd, tiny), Err(GpuError::Net(_))));
}

/// Zero update-operator weights of the official shapes (the encoder-only fixture has none).
fn add_zero_update(sd: &mut StateDict, d: usize) {
    let mut add = |k: &str, shape: &[usize]| {
        let n = shape.iter().product();
        sd.tensors
            .insert(k.to_string(), Tensor::f32(shape.to_vec(), vec![0.0; n]));
    };
    for l in ["corr.2", "corr.5", "c1.0", "c1.2", "c2.0", "c2.2"] {
        add(&format!("update.{l}.weight"), &[d, d]);
        add(&format!("update.{l}.bias"), &[d]);
    }
    add("update.corr.0.weight", &[d, 882]);
    add("update.corr.0.bias", &[d]);
    for l in ["norm", "corr.3", "gru.0", "gru.2"] {
        add(&format!("update.{l}.weight"), &[d]);
        add(&format!("update.{l}.bias"), &[d]);
    }
    for a in ["agg_kk", "agg_ij"] {
        for f in ["f", "g", "h"] {
            add(&format!("update.{a}.{f}.weight"), &[d, d]);
            add(&format!("update.{a}.{f}.bias"), &[d]);
        }
    }
    for g in ["gru.1", "gru.3"] {
        for f in ["gate.0", "res.0", "res.2"] {
            add(&format!("update.{g}.{f}.weight"), &[d, d]);
            add(&format!("update.{g}.{f}.bias"), &[d]);
        }
    }
    for h in ["d.1", "w.1"] {
        add(&format!("update.{h}.weight"), &[2, d]);
        add(&format!("update.{h}.bias"), &[2]);
    }
}
