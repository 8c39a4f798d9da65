//! The tracker's front end on both backends: `GpuFrontEnd` against `DevoFrontEnd` (CPU) on the
//! small random-weight network, through every call of the `FrontEnd` trait. Skips with a message
//! only when the machine has no GPU adapter at all.

use pipeline::net::{DevoNet, StateDict, Tensor, Threads};
use pipeline::track::stereo::{best_candidate, disparity_offsets, subpixel_offset};
use pipeline::track::{
    DevoFrontEnd, EdgeRef, FRESH_STATE, FeatureGrid, FrontEnd, FrontEndError, Intrinsics, PatchRef,
    StateSet, StereoBest, StereoGeometry, Tracker, TrackerConfig,
};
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
    let t = StateSet::Temporal;
    let mut hg = vec![0.0; e * d];
    let (mut dc, mut dg, mut wc, mut wg) = (
        vec![0.0; 2 * e],
        vec![0.0; 2 * e],
        vec![0.0; 2 * e],
        vec![0.0; 2 * e],
    );
    cpu.remap_states(t, &vec![FRESH_STATE; e]).unwrap();
    gpu.remap_states(t, &vec![FRESH_STATE; e]).unwrap();
    for _ in 0..2 {
        cpu.update(t, &edges, &coords, &mut dc, &mut wc).unwrap();
        gpu.update(t, &edges, &coords, &mut dg, &mut wg).unwrap();
    }
    gpu.read_states(t, 0, &mut hg).unwrap();
    check("update hidden (2 iterations)", &hg, cpu.states().get(t));
    check("update delta", &dg, &dc);
    check("update weight", &wg, &wc);
    // The edge list changes as the tracker's does: rows dropped from the middle, moved, and new
    // rows appended; both front ends keep the survivors' states and carry on alike.
    let map: Vec<u32> = (0..e as u32)
        .filter(|r| r % 3 != 1)
        .rev()
        .chain([FRESH_STATE; 3])
        .collect();
    let edges2: Vec<EdgeRef> = map
        .iter()
        .map(|&r| edges[if r == FRESH_STATE { 0 } else { r as usize }])
        .collect();
    let coords2: Vec<f32> = map
        .iter()
        .flat_map(|&r| {
            let r = if r == FRESH_STATE { 0 } else { r as usize };
            coords[r * 18..(r + 1) * 18].iter().map(|c| c + 0.1)
        })
        .collect();
    let before_c = cpu.states().get(t).to_vec();
    cpu.remap_states(t, &map).unwrap();
    gpu.remap_states(t, &map).unwrap();
    let e2 = map.len();
    let mut hg2 = vec![0.0; e2 * d];
    gpu.read_states(t, 0, &mut hg2).unwrap();
    for (w, &r) in map.iter().enumerate() {
        let (rc, rg) = (
            &cpu.states().get(t)[w * d..(w + 1) * d],
            &hg2[w * d..(w + 1) * d],
        );
        if r == FRESH_STATE {
            assert!(rc.iter().chain(rg).all(|&v| v == 0.0), "row {w}: fresh");
        } else {
            let r = r as usize;
            assert_eq!(rc, &before_c[r * d..(r + 1) * d], "CPU row {w} ← {r}");
            assert_eq!(rg, &hg[r * d..(r + 1) * d], "GPU row {w} ← {r}");
        }
    }
    let (mut dc, mut dg, mut wc, mut wg) = (
        vec![0.0; 2 * e2],
        vec![0.0; 2 * e2],
        vec![0.0; 2 * e2],
        vec![0.0; 2 * e2],
    );
    cpu.update(t, &edges2, &coords2, &mut dc, &mut wc).unwrap();
    gpu.update(t, &edges2, &coords2, &mut dg, &mut wg).unwrap();
    gpu.read_states(t, 0, &mut hg2).unwrap();
    check("update hidden after the remap", &hg2, cpu.states().get(t));
    check("update delta after the remap", &dg, &dc);
    // A map past the set's rows is an error on both, and changes nothing.
    assert!(cpu.remap_states(t, &[e2 as u32]).is_err());
    assert!(gpu.remap_states(t, &[e2 as u32]).is_err());
    assert_eq!(gpu.state_rows(t).unwrap(), e2);
    assert_eq!(cpu.states().rows(t), e2);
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
    // Stereo states: a fresh block of 2·M rows, the patches' rows being the second half.
    let st = StateSet::Stereo;
    let mut hg = vec![0.0; m * d];
    let (mut wc, mut wg) = (vec![0.0; 2 * m], vec![0.0; 2 * m]);
    cpu.remap_states(st, &vec![FRESH_STATE; 2 * m]).unwrap();
    gpu.remap_states(st, &vec![FRESH_STATE; 2 * m]).unwrap();
    cpu.stereo_refine(&patches, m, &sc_coords, &mut wc).unwrap();
    gpu.stereo_refine(&patches, m, &sc_coords, &mut wg).unwrap();
    gpu.read_states(st, m, &mut hg).unwrap();
    check("stereo refine hidden", &hg, &cpu.states().get(st)[m * d..]);
    check("stereo refine weight", &wg, &wc);
    assert!(cpu.states().get(st)[..m * d].iter().all(|&v| v == 0.0));
    // Rows past the set are an error, not a panic.
    assert!(
        gpu.stereo_refine(&patches, m + 1, &sc_coords, &mut wg)
            .is_err()
    );
    assert!(
        cpu.stereo_refine(&patches, m + 1, &sc_coords, &mut wc)
            .is_err()
    );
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
        let t = StateSet::Temporal;
        f.remap_states(t, &vec![FRESH_STATE; e]).unwrap(); // A buffer clear: no bytes.
        for _ in 0..3 {
            f.update(t, &edges, &coords, &mut delta, &mut weight)
                .unwrap();
        }
        let t_upd = f.traffic();
        f.read_states(t, 0, &mut hid).unwrap();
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

/// Counts the state rows the update operator runs on (the rows a host-state front end sends up
/// and reads back).
struct Counting {
    inner: GpuFrontEnd,
    rows: usize,
}

impl FrontEnd for Counting {
    fn prepare(
        &mut self,
        w: usize,
        h: usize,
        m: usize,
        s: usize,
    ) -> Result<FeatureGrid, FrontEndError> {
        self.inner.prepare(w, h, m, s)
    }
    fn encode_left(
        &mut self,
        slot: u32,
        t: i64,
        v: &[f32],
        c: &mut [[f32; 2]],
    ) -> Result<(), FrontEndError> {
        self.inner.encode_left(slot, t, v, c)
    }
    fn encode_right(&mut self, slot: u32, v: &[f32]) -> Result<(), FrontEndError> {
        self.inner.encode_right(slot, v)
    }
    fn remap_states(&mut self, set: StateSet, map: &[u32]) -> Result<(), FrontEndError> {
        self.inner.remap_states(set, map)
    }
    fn update(
        &mut self,
        set: StateSet,
        e: &[EdgeRef],
        c: &[f32],
        d: &mut [f32],
        w: &mut [f32],
    ) -> Result<(), FrontEndError> {
        self.rows += e.len();
        self.inner.update(set, e, c, d, w)
    }
    fn stereo_scores(
        &mut self,
        p: &[PatchRef],
        o: &[f32],
        s: &mut [f32],
    ) -> Result<(), FrontEndError> {
        self.inner.stereo_scores(p, o, s)
    }
    fn stereo_best(
        &mut self,
        p: &[PatchRef],
        o: &[f32],
        step: usize,
        scratch: &mut Vec<f32>,
        out: &mut [StereoBest],
    ) -> Result<(), FrontEndError> {
        self.inner.stereo_best(p, o, step, scratch, out)
    }
    fn stereo_refine(
        &mut self,
        p: &[PatchRef],
        first_row: usize,
        c: &[f32],
        w: &mut [f32],
    ) -> Result<(), FrontEndError> {
        self.rows += 2 * p.len(); // Two operator passes.
        self.inner.stereo_refine(p, first_row, c, w)
    }
}

/// The whole tracker with the recurrent states in device banks against the same tracker with
/// them on the host (the behaviour before the banks): the same trajectory bit for bit through
/// appends, removal of old edges, keyframe removal and retirement, and no hidden state crossing
/// the bus — the host-state run reads back exactly `rows × dim_inet × 4` bytes more, `rows`
/// being every state row the update operator ran on. A third run with block matching on the
/// host side (`set_device_block_matching(false)`) gives the same poses bit for bit with more
/// bytes each way, and a fourth that uploads the stereo refinement's second pass again
/// (`set_repeat_refine(false)`) the same poses with more bytes up.
#[test]
fn tracker_keeps_hidden_states_on_the_device() {
    let bytes = data("small_checkpoint.pth");
    let sd = StateDict::from_bytes(&bytes).unwrap();
    let (w, h) = (96, 64);
    let cfg = TrackerConfig {
        patches_per_frame: 8,
        patch_lifetime: 3,
        removal_window: 5,
        optimization_window: 4,
        init_frames: 3,
        motion_probe_thresh: 0.0,
        keyframe_thresh: 2.0,
        ..TrackerConfig::default()
    };
    let intr = Intrinsics {
        fx: 80.0,
        fy: 80.0,
        cx: 48.0,
        cy: 32.0,
    };
    let geom = StereoGeometry {
        left: intr,
        right: intr,
        baseline_m: 0.1,
        width: w,
        height: h,
    };
    let io = net_fixtures::io("small_io.safetensors");
    let v0: &Tensor = &io["voxels"];
    let frames = 16;
    let mut runs = Vec::new();
    for (resident, device_bm, repeat) in [
        (true, true, true),
        (false, true, true),
        (true, false, true),
        (true, true, false),
    ] {
        let mut inner = GpuFrontEnd::new(sd.clone(), 42, 64).unwrap();
        inner.set_resident_states(resident);
        inner.set_device_block_matching(device_bm);
        inner.set_repeat_refine(repeat);
        let fe = Counting { inner, rows: 0 };
        let mut tr = match Tracker::new(cfg.clone(), geom, fe) {
            Ok(t) => t,
            Err(e) if e.to_string().contains("no GPU adapter") => {
                eprintln!("no Vulkan/Metal/DX12 adapter on this machine, test skipped: {e}");
                return;
            }
            Err(e) => panic!("{e}"),
        };
        let (mut shrank, mut initialised, mut kfs_max) = (0, 0, 0);
        let mut last_edges = 0;
        for f in 0..frames {
            let n = v0.data.len();
            let l: Vec<f32> = (0..n).map(|i| v0.data[(i + 37 * f) % n]).collect();
            let r: Vec<f32> = (0..n)
                .map(|i| 0.9 * v0.data[(i + 37 * f + 3) % n])
                .collect();
            let rep = tr.step(100_000 * (f as i64 + 1), &l, &r).unwrap();
            assert!(!rep.lost, "frame {f}");
            initialised += usize::from(rep.initialised);
            shrank += usize::from(rep.edges < last_edges);
            last_edges = rep.edges;
            kfs_max = kfs_max.max(rep.keyframes);
        }
        let traffic = tr.front_end().inner.traffic();
        let rows = tr.front_end().rows;
        let live = tr.front_end().inner.state_rows(StateSet::Temporal).unwrap();
        assert_eq!(live, tr.edges(), "temporal state rows = edges");
        eprintln!(
            "resident states {resident}, device block matching {device_bm}, repeated refinement pass {repeat}: {} KB up, {} KB down per frame; {rows} state rows updated, \
             {initialised} initialised frames, edge count fell {shrank} times, up to {kfs_max} keyframes",
            traffic.up_bytes as f64 / 1e3 / frames as f64,
            traffic.down_bytes as f64 / 1e3 / frames as f64,
        );
        assert!(initialised >= 10 && shrank >= 3, "{initialised} {shrank}");
        runs.push((tr.finish(), traffic, rows));
    }
    let d = DevoNet::from_state_dict(&sd).unwrap().dims().dim_inet as u64;
    let (tr_b, t_b, rows_b) = &runs[2];
    assert_eq!(rows_b, &runs[0].2);
    assert_eq!(
        tr_b, &runs[0].0,
        "host block matching: the same poses, bit for bit"
    );
    assert!(
        t_b.up_bytes > runs[0].1.up_bytes && t_b.down_bytes > runs[0].1.down_bytes,
        "host block matching {t_b:?}, device {:?}",
        runs[0].1
    );
    let (tr_p, t_p, rows_p) = &runs[3];
    assert_eq!(rows_p, &runs[0].2);
    assert_eq!(
        tr_p, &runs[0].0,
        "refinement re-uploaded: the same poses, bit for bit"
    );
    assert_eq!(t_p.down_bytes, runs[0].1.down_bytes);
    assert!(t_p.up_bytes > runs[0].1.up_bytes, "{t_p:?} {:?}", runs[0].1);
    let ((tr_r, t_r, rows_r), (tr_h, t_h, rows_h)) = (&runs[0], &runs[1]);
    assert_eq!(rows_r, rows_h);
    assert_eq!(tr_r.len(), tr_h.len());
    for (a, b) in tr_r.iter().zip(tr_h) {
        assert_eq!(a, b, "the same poses, bit for bit");
    }
    let hidden = *rows_r as u64 * d * 4;
    assert_eq!(t_h.down_bytes - t_r.down_bytes, hidden, "{t_r:?} {t_h:?}");
    // Up: the host run sends the same rows up; the banks' remaps upload their row maps instead
    // (4 bytes a row, plus a 64-byte parameter block), far less.
    let maps = t_r.up_bytes + hidden - t_h.up_bytes;
    assert!(
        maps < hidden / 8,
        "remap uploads {maps} bytes vs {hidden} of hidden states"
    );
}

/// `(best, score bits)` of a block-matching result, so NaNs compare equal bit for bit.
fn bm_bits(b: &StereoBest) -> (Option<u32>, [u32; 3]) {
    (b.best, b.scores.map(f32::to_bits))
}

/// The per-patch reduction the tracker now asks for gives what it computed from the full rows
/// before (`best_candidate`, then `subpixel_offset` on the row), on rows with ties, NaNs,
/// infinities, winners at either end and steps past the row.
#[test]
fn stereo_best_reduces_as_the_full_row_did() {
    let nan = f32::NAN;
    let rows: [&[f32]; 9] = [
        &[0.1, 0.7, 0.3, 0.7, 0.2, 0.1, 0.65, 0.69, 0.4],
        &[nan, nan, nan],
        &[nan, 2.0, f32::INFINITY, 1.0, 1.5, 1.9],
        &[5.0, 1.0, 2.0, 3.0, 4.0, 4.5, 4.9, 4.0, 3.0],
        &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0],
        &[0.0; 6],
        &[-0.0, 0.0, -1.0, nan, 3.0, 2.0, 2.9, 1.0, 3.1],
        &[1.0],
        &[],
    ];
    for row in rows {
        for step in [0, 1, 2, 4, 9, 100] {
            let b = StereoBest::of(row, step);
            let old = best_candidate(row);
            assert_eq!(b.best.map(|s| s as usize), old, "{row:?} step {step}");
            let s = old.unwrap_or(0);
            assert_eq!(
                b.subpixel().to_bits(),
                subpixel_offset(row, s, step).to_bits(),
                "{row:?} step {step}"
            );
        }
    }
}

/// Block matching with the candidates generated and reduced on the device against the path it
/// replaced (every candidate's coordinates up, every score down, reduced on the host) and the
/// CPU front end: the same scores and winners bit for bit between the two GPU paths, the CPU's
/// scores within the parity tolerance, and exactly the bytes the searches define.
#[test]
fn device_block_matching_gives_the_same_bits_and_crosses_fewer_bytes() {
    let bytes = data("small_checkpoint.pth");
    let sd = StateDict::from_bytes(&bytes).unwrap();
    let (w, h, m, slots) = (96, 64, 16, 2);
    let mut fronts = Vec::new();
    for device in [true, false] {
        let mut f = GpuFrontEnd::new(sd.clone(), 42, 64).unwrap();
        f.set_device_block_matching(device);
        match f.prepare(w, h, m, slots) {
            Ok(_) => fronts.push(f),
            Err(e) if e.to_string().contains("no GPU adapter") => {
                eprintln!(
                    "no Vulkan/Metal/DX12 adapter on this machine, block-matching test skipped: {e}"
                );
                return;
            }
            Err(e) => panic!("{e}"),
        }
    }
    let mut cpu = DevoFrontEnd::new(DevoNet::from_state_dict(&sd).unwrap(), Threads::Single, 42);
    cpu.prepare(w, h, m, slots).unwrap();
    let io = net_fixtures::io("small_io.safetensors");
    let v0: &Tensor = &io["voxels"];
    let v1: Vec<f32> = v0.data.iter().rev().map(|x| 0.8 * x).collect();
    let mut centres = [vec![[0.0f32; 2]; m], vec![[0.0f32; 2]; m]];
    for (s, v) in [&v0.data, &v1].into_iter().enumerate() {
        let right: Vec<f32> = v.iter().map(|x| 0.9 * x + 0.01).collect();
        for f in fronts.iter_mut() {
            f.encode_left(s as u32, 0, v, &mut centres[s]).unwrap();
            f.encode_right(s as u32, &right).unwrap();
        }
        cpu.encode_left(s as u32, 0, v, &mut centres[s]).unwrap();
        cpu.encode_right(s as u32, &right).unwrap();
    }
    // Slot 0's patches, then both slots' (more searches than one frame's patches: the device
    // buffers grow), with fractional centres and one far outside the map (zero padding).
    let refs = |slots: &[u32]| -> Vec<PatchRef> {
        let mut v = Vec::new();
        for &s in slots {
            for (p, &[x, y]) in centres[s as usize].iter().enumerate() {
                let jitter = (p % 4) as f32 * 0.3;
                v.push(PatchRef {
                    slot: s,
                    patch: p as u32,
                    frame_id: s as i64,
                    centre: if p == 5 {
                        [-40.0, y]
                    } else {
                        [x + jitter, y - jitter]
                    },
                });
            }
        }
        v
    };
    let mut offsets = Vec::new();
    disparity_offsets(32, -1.25, &mut offsets);
    let calls: [(Vec<PatchRef>, Vec<f32>); 3] = [
        (refs(&[0]), offsets.clone()),
        (refs(&[0, 1]), offsets.clone()),
        (refs(&[1, 0]), vec![0.0, 0.25, 0.5, 3.0, 7.75]),
    ];
    let step = 4;
    for (call, (patches, offs)) in calls.iter().enumerate() {
        let (p, n) = (patches.len(), offs.len());
        let mut scores = Vec::new();
        let mut bests = Vec::new();
        let mut traffic = Vec::new();
        for f in fronts.iter_mut() {
            let mut sc = vec![0.0; p * n];
            f.stereo_scores(patches, offs, &mut sc).unwrap();
            let t0 = f.traffic();
            let mut best = vec![StereoBest::NONE; p];
            let mut scratch = Vec::new();
            f.stereo_best(patches, offs, step, &mut scratch, &mut best)
                .unwrap();
            traffic.push(f.traffic().since(t0));
            scores.push(sc);
            bests.push(best);
        }
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&scores[0]),
            bits(&scores[1]),
            "call {call}: device candidates, the same scores bit for bit"
        );
        let mut sc = vec![0.0; p * n];
        cpu.stereo_scores(patches, offs, &mut sc).unwrap();
        check(
            &format!("call {call}: block-matching scores"),
            &scores[0],
            &sc,
        );
        assert!(scores[0][5 * n..6 * n].iter().all(|&v| v == 0.0), "padding");
        for q in 0..p {
            let row = &scores[0][q * n..(q + 1) * n];
            let want = bm_bits(&StereoBest::of(row, step));
            assert_eq!(
                bm_bits(&bests[0][q]),
                want,
                "call {call}, patch {q}: device"
            );
            assert_eq!(bm_bits(&bests[1][q]), want, "call {call}, patch {q}: host");
        }
        // The device path sends 16 bytes per search, the offsets when they change (not at the
        // second call, whose offsets are the first's; the stereo_scores call before each has
        // already sent them) and two parameter blocks; it reads back 16 bytes per search.
        let (dev, host) = (traffic[0], traffic[1]);
        assert_eq!(
            dev.up_bytes,
            (16 * p + 2 * 64) as u64,
            "call {call}: {dev:?}"
        );
        assert_eq!(dev.down_bytes, (16 * p) as u64, "call {call}: {dev:?}");
        // The host path: per candidate an edge (8 bytes) and 18 coordinates up, one score down.
        assert_eq!(host.down_bytes, (4 * p * n) as u64, "call {call}: {host:?}");
        assert!(
            host.up_bytes >= (80 * p * n) as u64,
            "call {call}: {host:?}"
        );
        eprintln!(
            "{p} patches × {n} candidates: up {} → {} bytes, down {} → {} bytes",
            host.up_bytes, dev.up_bytes, host.down_bytes, dev.down_bytes
        );
    }
    // A search outside the store or a bad slot is an error, not a panic.
    let engine_bad = PatchRef {
        slot: 9,
        patch: 0,
        frame_id: 0,
        centre: [1.0, 1.0],
    };
    let mut best = vec![StereoBest::NONE; 1];
    let mut scratch = Vec::new();
    assert!(
        fronts[0]
            .stereo_best(&[engine_bad], &offsets, step, &mut scratch, &mut best)
            .is_err()
    );
    assert!(
        fronts[0]
            .stereo_best(&calls[0].0, &offsets, step, &mut scratch, &mut best)
            .is_err(),
        "too few results"
    );
}
