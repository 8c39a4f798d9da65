//! Parity of every network module against the PyTorch reference (training/devo_ref), on the
//! random-weight fixtures in tests/data/net (written by training/make_fixtures.py).
//!
//! The metric is the norm-relative error `max|rust − torch| / max|torch|`; the bound is 1e-4.

use std::collections::BTreeMap;

use events::Polarity;
use pipeline::net::{
    CORR_FEATURES, CorrEdge, CorrPyramid, DevoNet, Edges, FixedUniforms, FrameFeatures,
    FrameScratch, PatchSelector, SourceFormat, StateDict, Tensor, Threads, UpdateOut,
    UpdateScratch, WeightsError, correlation, correlation_par, correlation_r0, patchify,
};
use pipeline::voxel::{RectifiedEvent, VoxelGrid};

const TOL: f64 = 1e-4;

#[path = "../../tests/common/net_fixtures.rs"]
mod net_fixtures;
use net_fixtures::{data, io};

/// `max|a − b| / max|b|`, asserting it is within `TOL`; returns it for the report.
fn check(what: &str, a: &[f32], b: &[f32]) -> f64 {
    net_fixtures::check_rel("parity", what, a, b, TOL)
}

fn small_net() -> DevoNet {
    DevoNet::from_bytes(&data("small_checkpoint.pth")).expect("small checkpoint loads")
}

#[test]
fn voxel_grid_and_std_normalisation_match_reference() {
    let t = io("small_io.safetensors");
    let (ts, xs, ys, ps) = (
        &t["events_t"].data,
        &t["events_x"].data,
        &t["events_y"].data,
        &t["events_p"].data,
    );
    let evs: Vec<RectifiedEvent> = (0..ts.len())
        .map(|i| {
            RectifiedEvent::new(
                ts[i] as i64,
                xs[i],
                ys[i],
                if ps[i] != 0.0 {
                    Polarity::On
                } else {
                    Polarity::Off
                },
            )
        })
        .collect();
    let mut g = VoxelGrid::new(96, 64);
    g.rebuild(&evs, 50_000, 0);
    check("voxels_raw", g.data(), &t["voxels_raw"].data);
    g.normalize_std();
    check("voxels_std", g.data(), &t["voxels"].data);
}

#[test]
fn checkpoint_legacy_and_safetensors_give_the_same_network() {
    let a = small_net();
    assert_eq!(a.info().format, SourceFormat::PthCheckpoint);
    let d = a.dims();
    assert_eq!(
        (d.bins, d.dim, d.dim_fnet, d.dim_inet, d.corr_dim),
        (5, 8, 16, 32, 882)
    );
    assert_eq!(a.info().tensors, 102);
    let b = DevoNet::from_bytes(&data("small_legacy_fp16.pth")).expect("legacy fp16 loads");
    assert_eq!(b.info().format, SourceFormat::PthStateDict);
    assert_eq!(b.info().tensors, 102, "update.lmbda dropped");
    let c = DevoNet::from_bytes(&data("small.safetensors")).expect("safetensors loads");
    assert_eq!(c.info().format, SourceFormat::Safetensors);
    assert_eq!(a.info().params, c.info().params);
    // Same outputs from all three (fp16 weights within fp16 rounding).
    let t = io("small_io.safetensors");
    let run = |n: &DevoNet| {
        let mut s = FrameScratch::new(Threads::Single);
        let mut out = FrameFeatures::default();
        n.encode(&t["voxels"].data, 64, 96, true, &mut s, &mut out)
            .unwrap();
        out
    };
    let (fa, fb, fc) = (run(&a), run(&b), run(&c));
    assert_eq!(fa.fmap, fc.fmap);
    assert_eq!(fa.imap, fc.imap);
    let err = fa
        .imap
        .iter()
        .zip(&fb.imap)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(err < 0.05, "fp16 weights drift {err}");
}

#[test]
fn small_encoders_and_scorer_match_reference() {
    let net = small_net();
    let t = io("small_io.safetensors");
    let mut s = FrameScratch::new(Threads::All);
    let mut out = FrameFeatures::default();
    net.encode(&t["voxels"].data, 64, 96, true, &mut s, &mut out)
        .unwrap();
    assert_eq!((out.h, out.w, out.sh, out.sw), (16, 24, 14, 22));
    check("small fnet/4", &out.fmap, &t["fmap"].data);
    check("small inet/4", &out.imap, &t["imap"].data);
    check("small scorer", &out.scores, &t["scores"].data);
    // Running again on the same scratch gives bit-identical results.
    let first = out.clone();
    net.encode(&t["voxels"].data, 64, 96, true, &mut s, &mut out)
        .unwrap();
    assert_eq!(first.fmap, out.fmap);
    assert_eq!(first.scores, out.scores);
}

/// Zero update-operator weights of the official shapes (for encoder-only fixtures).
pub fn add_zero_update(sd: &mut StateDict, d: usize) {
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

#[test]
fn full_size_encoders_match_reference() {
    let mut sd = StateDict::from_bytes(&data("full_encoders_fp16.safetensors")).unwrap();
    // The fixture holds only `patchify.*`; the update operator is not under test here.
    add_zero_update(&mut sd, 384);
    let net = DevoNet::from_state_dict(&sd).expect("full-size net builds");
    assert_eq!(
        net.info().params,
        [184_576, 201_216, 6_465, 3_004_804],
        "network.md §8.3"
    );
    assert_eq!(net.info().total_params(), 3_397_061);
    let t = io("full_encoders_io.safetensors");
    let mut s = FrameScratch::new(Threads::All);
    let mut out = FrameFeatures::default();
    net.encode(&t["voxels"].data, 32, 128, true, &mut s, &mut out)
        .unwrap();
    check("full fnet/4", &out.fmap, &t["fmap"].data);
    check("full inet/4", &out.imap, &t["imap"].data);
    check("full scorer", &out.scores, &t["scores"].data);
}

#[test]
fn patch_selection_with_fixed_uniforms_and_patchify_match_reference() {
    let t = io("small_io.safetensors");
    let u: Vec<f64> = t["uniforms"].data.iter().map(|&v| v as f64).collect();
    let m = 16;
    let mut centres = vec![[0.0f32; 2]; m];
    PatchSelector::new()
        .select(
            &t["scores"].data,
            14,
            22,
            m,
            &mut FixedUniforms::new(&u),
            &mut centres,
        )
        .unwrap();
    let flat: Vec<f32> = centres.iter().flatten().copied().collect();
    assert_eq!(flat, t["centres"].data, "selected centres");
    let (c, h, w) = (16, 16, 24);
    let mut g = vec![0.0; m * c * 9];
    patchify(&t["fmap"].data, c, h, w, &centres, 1, false, &mut g);
    check("patchify gmap", &g, &t["gmap"].data);
    let mut ip = vec![0.0; m * 32];
    patchify(&t["imap"].data, 32, h, w, &centres, 0, false, &mut ip);
    check("patchify imap", &ip, &t["ipatch"].data);
    let frac: Vec<[f32; 2]> = t["centres_frac"]
        .data
        .chunks(2)
        .map(|p| [p[0], p[1]])
        .collect();
    patchify(&t["fmap"].data, c, h, w, &frac, 1, false, &mut g);
    check("patchify fractional", &g, &t["gmap_frac"].data);
}

fn corr_inputs(t: &BTreeMap<String, Tensor>) -> (Vec<f32>, [CorrPyramid; 2], Vec<CorrEdge>) {
    let (c, h, w) = (16, 16, 24);
    let centres: Vec<[f32; 2]> = t["centres"].data.chunks(2).map(|p| [p[0], p[1]]).collect();
    let mut g = vec![0.0; centres.len() * 9 * c];
    patchify(&t["fmap"].data, c, h, w, &centres, 1, true, &mut g);
    let mut p0 = CorrPyramid::new(c, h, w);
    p0.build(&t["fmap"].data);
    let mut p1 = CorrPyramid::new(c, h, w);
    p1.build(&t["fmap2"].data);
    let edges = net_fixtures::corr_edges(t);
    (g, [p0, p1], edges)
}

#[test]
fn correlation_matches_reference() {
    let t = io("small_io.safetensors");
    let (g, [p0, p1], edges) = corr_inputs(&t);
    let mut out = vec![0.0; edges.len() * CORR_FEATURES];
    correlation(&g, &[&p0, &p1], &edges, &t["coords"].data, &mut out);
    check("correlation r=3", &out, &t["corr"].data);
    let mut r0 = vec![0.0; edges.len() * 9];
    correlation_r0(&g, &[&p0, &p1], &edges, &t["coords"].data, &mut r0);
    check("correlation r=0", &r0, &t["corr_r0"].data);
}

#[test]
fn parallel_correlation_is_the_serial_one_bit_for_bit() {
    let t = io("small_io.safetensors");
    let (g, [p0, p1], edges) = corr_inputs(&t);
    // Enough edges for the split to happen (the fixture's repeated with shifted coordinates).
    let reps = 300 / edges.len() + 1;
    let big: Vec<CorrEdge> = (0..reps).flat_map(|_| edges.iter().copied()).collect();
    let coords: Vec<f32> = (0..reps)
        .flat_map(|r| t["coords"].data.iter().map(move |&c| c + 0.37 * r as f32))
        .collect();
    let mut serial = vec![0.0; big.len() * CORR_FEATURES];
    correlation(&g, &[&p0, &p1], &big, &coords, &mut serial);
    let mut par = vec![1.0; big.len() * CORR_FEATURES];
    correlation_par(&g, &[&p0, &p1], &big, &coords, &mut par, Threads::All);
    assert!(
        serial
            .iter()
            .zip(&par)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "parallel correlation differs"
    );
}

#[test]
fn one_update_step_matches_reference() {
    let net = small_net();
    let t = io("small_io.safetensors");
    let to_i = |k: &str| t[k].data.iter().map(|&v| v as i64).collect::<Vec<_>>();
    let (ii, jj, kk) = (to_i("ii"), to_i("jj"), to_i("kk"));
    let e = kk.len();
    let mut hidden = t["net"].data.clone();
    let (mut delta, mut weight) = (vec![0.0; 2 * e], vec![0.0; 2 * e]);
    // Deliberately too small: the scratch must grow.
    let mut s = UpdateScratch::new(4, 32, Threads::Single);
    net.update()
        .forward(
            &mut hidden,
            &t["inp"].data,
            &t["corr"].data,
            Edges {
                ii: &ii,
                jj: &jj,
                kk: &kk,
            },
            UpdateOut {
                delta: &mut delta,
                weight: &mut weight,
            },
            &mut s,
        )
        .unwrap();
    check("update net", &hidden, &t["net_out"].data);
    check("update delta", &delta, &t["delta"].data);
    check("update weight", &weight, &t["weight"].data);
}

#[test]
fn bad_files_give_errors_naming_key_and_shapes() {
    let good = data("small.safetensors");
    let sd = StateDict::from_bytes(&good).unwrap();
    // Wrong shape.
    let mut bad = sd.clone();
    bad.tensors.get_mut("update.c1.0.weight").unwrap().shape = vec![32, 31];
    match DevoNet::from_state_dict(&bad) {
        Err(WeightsError::ShapeMismatch {
            key,
            expected,
            found,
        }) => {
            assert_eq!(key, "update.c1.0.weight");
            assert_eq!((expected, found), (vec![32, 32], vec![32, 31]));
        }
        other => panic!("expected a shape mismatch, got {other:?}"),
    }
    // Missing key.
    let mut bad = sd.clone();
    bad.tensors.remove("patchify.scorer.scorer.4.bias");
    let e = DevoNet::from_state_dict(&bad).unwrap_err();
    assert_eq!(
        e,
        WeightsError::MissingKey {
            key: "patchify.scorer.scorer.4.bias".into()
        }
    );
    assert!(e.to_string().contains("patchify.scorer.scorer.4.bias"));
    // Unexpected key.
    let mut bad = sd.clone();
    bad.tensors
        .insert("update.extra".into(), Tensor::f32(vec![1], vec![0.0]));
    assert!(
        matches!(DevoNet::from_state_dict(&bad), Err(WeightsError::UnexpectedKey { key, .. }) if key == "update.extra")
    );
    // Mismatched file: the small network's update operator with full-size encoders.
    let mut mixed = StateDict::from_bytes(&data("full_encoders_fp16.safetensors")).unwrap();
    for (k, v) in &sd.tensors {
        if k.starts_with("update.") {
            mixed.tensors.insert(k.clone(), v.clone());
        }
    }
    let e = DevoNet::from_state_dict(&mixed).unwrap_err();
    assert!(
        matches!(&e, WeightsError::ShapeMismatch { key, .. } if key.starts_with("update.")),
        "{e}"
    );
    // Truncated files, at many cut points: always an error, never a panic.
    for bytes in [
        good.clone(),
        data("small_checkpoint.pth"),
        data("small_legacy_fp16.pth"),
    ] {
        for cut in [1, 7, 100, bytes.len() / 3, bytes.len() / 2, bytes.len() - 1] {
            assert!(DevoNet::from_bytes(&bytes[..cut]).is_err(), "cut at {cut}");
        }
    }
    // A flipped byte inside a .pth is caught by the zip CRC.
    let mut pth = data("small_checkpoint.pth");
    let mid = pth.len() / 2;
    pth[mid] ^= 0x40;
    assert!(
        DevoNet::from_bytes(&pth).is_err(),
        "corrupt byte in .pth accepted"
    );
}
