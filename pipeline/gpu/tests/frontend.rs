//! The tracker's front end on both backends: `GpuFrontEnd` against `DevoFrontEnd` (CPU) on the
//! small random-weight network, through every call of the `FrontEnd` trait. Skips with a message
//! only when the machine has no GPU adapter at all.

use pipeline::net::{DevoNet, StateDict, Tensor, Threads};
use pipeline::track::{DevoFrontEnd, EdgeRef, FrontEnd, PatchRef};
use pipeline_gpu::GpuFrontEnd;

#[path = "../../../tests/common/net_fixtures.rs"]
mod net_fixtures;
use net_fixtures::data;

fn check(what: &str, a: &[f32], b: &[f32]) {
    net_fixtures::check_rel("front end", what, a, b, 1e-3);
}

#[test]
fn gpu_front_end_matches_the_cpu_front_end() {
    let bytes = data("small_checkpoint.pth");
    let sd = StateDict::from_bytes(&bytes).unwrap();
    let mut gpu = GpuFrontEnd::new(sd.clone(), 42, 8).unwrap();
    let (w, h, m, slots) = (96, 64, 16, 2);
    match gpu.prepare(w, h, m, slots) {
        Ok(_) => {}
        Err(e) if e.to_string().contains("no GPU adapter") => {
            eprintln!("no Vulkan/Metal/DX12 adapter on this machine, GPU front end skipped: {e}");
            return;
        }
        Err(e) => panic!("{e}"),
    }
    let mut cpu = DevoFrontEnd::new(DevoNet::from_state_dict(&sd).unwrap(), Threads::Single, 42);
    let gc = cpu.prepare(w, h, m, slots).unwrap();
    assert_eq!(gc, gpu.prepare(w, h, m, slots).unwrap(), "same grid");
    let io = net_fixtures::io("small_io.safetensors");
    let v0: &Tensor = &io["voxels"];
    let v1: Vec<f32> = v0.data.iter().rev().map(|x| 0.8 * x).collect();
    let mut cc = [vec![[0.0f32; 2]; m], vec![[0.0f32; 2]; m]];
    let mut gcn = [vec![[0.0f32; 2]; m], vec![[0.0f32; 2]; m]];
    for (s, v) in [&v0.data, &v1].into_iter().enumerate() {
        cpu.encode_left(s as u32, 0, v, &mut cc[s]).unwrap();
        gpu.encode_left(s as u32, 0, v, &mut gcn[s]).unwrap();
        assert_eq!(cc[s], gcn[s], "slot {s}: the same patches selected");
        let right: Vec<f32> = v.iter().map(|x| 0.9 * x).collect();
        cpu.encode_right(s as u32, &right).unwrap();
        gpu.encode_right(s as u32, &right).unwrap();
    }
    // Temporal edges: every patch of slot 0 into slot 1 and into its own frame.
    let mut edges = Vec::new();
    let mut coords = Vec::new();
    for (tgt, jj) in [(1u32, 1i64), (0, 0)] {
        for (p, &[x, y]) in cc[0].iter().enumerate() {
            edges.push(EdgeRef {
                source_slot: 0,
                patch: p as u32,
                target_slot: tgt,
                ii: 0,
                jj,
            });
            for axis in 0..2 {
                for k in 0..9 {
                    let (dx, dy) = ((k % 3) as f32 - 1.0, (k / 3) as f32 - 1.0);
                    coords.push(if axis == 0 {
                        x + dx + 0.37
                    } else {
                        y + dy - 0.21
                    });
                }
            }
        }
    }
    let e = edges.len();
    let d = gc.hidden_dim;
    let (mut hc, mut hg) = (vec![0.0; e * d], vec![0.0; e * d]);
    let (mut dc, mut dg, mut wc, mut wg) = (
        vec![0.0; 2 * e],
        vec![0.0; 2 * e],
        vec![0.0; 2 * e],
        vec![0.0; 2 * e],
    );
    for _ in 0..2 {
        cpu.update(&edges, &coords, &mut hc, &mut dc, &mut wc)
            .unwrap();
        gpu.update(&edges, &coords, &mut hg, &mut dg, &mut wg)
            .unwrap();
    }
    check("update hidden (2 iterations)", &hg, &hc);
    check("update delta", &dg, &dc);
    check("update weight", &wg, &wc);
    // Stereo block matching and refinement on slot 0's patches.
    let patches: Vec<PatchRef> = (0..m)
        .map(|p| PatchRef {
            slot: 0,
            patch: p as u32,
            frame_id: 0,
            centre: cc[0][p],
        })
        .collect();
    let offsets = [0.0, 0.5, 1.0, 2.0, 3.0];
    let (mut sc, mut sg) = (vec![0.0; m * offsets.len()], vec![0.0; m * offsets.len()]);
    cpu.stereo_scores(&patches, &offsets, &mut sc).unwrap();
    gpu.stereo_scores(&patches, &offsets, &mut sg).unwrap();
    check("stereo scores", &sg, &sc);
    let sc_coords: Vec<f32> = coords[..m * 18].iter().map(|c| c - 0.6).collect();
    let (mut hc, mut hg) = (vec![0.0; m * d], vec![0.0; m * d]);
    let (mut wc, mut wg) = (vec![0.0; 2 * m], vec![0.0; 2 * m]);
    cpu.stereo_refine(&patches, &sc_coords, &mut hc, &mut wc)
        .unwrap();
    gpu.stereo_refine(&patches, &sc_coords, &mut hg, &mut wg)
        .unwrap();
    check("stereo refine hidden", &hg, &hc);
    check("stereo refine weight", &wg, &wc);
    // Bad slots are errors, not panics.
    assert!(gpu.encode_right(7, &v1).is_err());
}

/// The device's context store against the host copy it replaced: the same calls give the same
/// bits, and the bytes saved are exactly the context rows (down once per left frame, up once
/// per update call) less the store's row indices.
#[test]
fn resident_context_gives_the_same_bits_and_crosses_fewer_bytes() {
    let bytes = data("small_checkpoint.pth");
    let sd = StateDict::from_bytes(&bytes).unwrap();
    let (w, h, m, slots) = (96, 64, 16, 2);
    let mut fronts = Vec::new();
    for resident in [true, false] {
        let mut f = GpuFrontEnd::new(sd.clone(), 42, 64).unwrap();
        f.set_resident_context(resident);
        match f.prepare(w, h, m, slots) {
            Ok(_) => fronts.push(f),
            Err(e) if e.to_string().contains("no GPU adapter") => {
                eprintln!(
                    "no Vulkan/Metal/DX12 adapter on this machine, context store test skipped: {e}"
                );
                return;
            }
            Err(e) => panic!("{e}"),
        }
    }
    let d = fronts[0].engine().unwrap().dims().dim_inet;
    let io = net_fixtures::io("small_io.safetensors");
    let v0: &Tensor = &io["voxels"];
    let v1: Vec<f32> = v0.data.iter().rev().map(|x| 0.8 * x).collect();
    let mut outs = Vec::new();
    let mut traffic = Vec::new();
    for f in &mut fronts {
        let t0 = f.traffic();
        let mut centres = [vec![[0.0f32; 2]; m], vec![[0.0f32; 2]; m]];
        for (s, v) in [&v0.data, &v1].into_iter().enumerate() {
            f.encode_left(s as u32, 0, v, &mut centres[s]).unwrap();
            f.encode_right(s as u32, v).unwrap();
        }
        let t_enc = f.traffic();
        // Every patch of both slots into the other slot: 2·M edges.
        let mut edges = Vec::new();
        let mut coords = Vec::new();
        for (src, tgt) in [(0u32, 1u32), (1, 0)] {
            for (p, &[x, y]) in centres[src as usize].iter().enumerate() {
                edges.push(EdgeRef {
                    source_slot: src,
                    patch: p as u32,
                    target_slot: tgt,
                    ii: src as i64,
                    jj: tgt as i64,
                });
                for axis in 0..2 {
                    for k in 0..9 {
                        let off = if axis == 0 {
                            (k % 3) as f32 - 0.8
                        } else {
                            (k / 3) as f32 - 1.1
                        };
                        coords.push(if axis == 0 { x + off } else { y + off });
                    }
                }
            }
        }
        let e = edges.len();
        let (mut hid, mut delta, mut weight) =
            (vec![0.0; e * d], vec![0.0; 2 * e], vec![0.0; 2 * e]);
        for _ in 0..3 {
            f.update(&edges, &coords, &mut hid, &mut delta, &mut weight)
                .unwrap();
        }
        let t_upd = f.traffic();
        outs.push((centres, hid, delta, weight));
        traffic.push((t_enc.since(t0), t_upd.since(t_enc), e));
    }
    assert_eq!(outs[0].0, outs[1].0, "the same patches");
    assert_eq!(outs[0].1, outs[1].1, "hidden states, bit for bit");
    assert_eq!(outs[0].2, outs[1].2, "deltas, bit for bit");
    assert_eq!(outs[0].3, outs[1].3, "weights, bit for bit");
    let ((enc_r, upd_r, e), (enc_h, upd_h, _)) = (traffic[0], traffic[1]);
    // Encoding: the host copy reads each left frame's M context rows back.
    assert_eq!(enc_r.up_bytes, enc_h.up_bytes, "{enc_r:?} {enc_h:?}");
    assert_eq!(enc_h.down_bytes - enc_r.down_bytes, (2 * m * d * 4) as u64);
    // Update: the host copy uploads E context rows per call; the store takes E row indices and
    // one parameter block for its gather.
    assert_eq!(upd_r.down_bytes, upd_h.down_bytes);
    assert_eq!(
        upd_h.up_bytes + 3 * (e * 4 + 64) as u64 - upd_r.up_bytes,
        (3 * e * d * 4) as u64,
        "{upd_r:?} {upd_h:?}"
    );
    eprintln!(
        "small network (dim_inet {d}), {e} edges, 3 updates: up {} → {} bytes, down {} → {} bytes; 2 left frames: down {} → {} bytes",
        upd_h.up_bytes,
        upd_r.up_bytes,
        upd_h.down_bytes,
        upd_r.down_bytes,
        enc_h.down_bytes,
        enc_r.down_bytes
    );
}
