//! Per-module timing of the network on the CPU and GPU backends in one run (`sdevo bench`, the
//! `backend_timing` example): the right frame's fnet, the left frame's fnet + inet + scorer, the
//! correlation, the update operator, and correlation + update for a given number of edges, at a
//! given input size and network size. Inputs are random (weights too unless given), which does
//! not change the cost of any module.
//!
//! Each round times every module once on each backend (alternating, so both see the same load)
//! and the best of the rounds is kept; one untimed warm-up round comes first (first dispatches
//! compile pipelines or page in memory). The GPU side includes its uploads and read-backs: the
//! voxel grid up and the score map down for the left frame; hidden state, context and edge
//! arrays up and hidden state and heads down for the update (in `corr+update` the correlation
//! stays on the device).

use std::time::Instant;

use pipeline::net::{
    CORR_FEATURES, CorrEdge, CorrPyramid, DevoNet, Edges, FrameFeatures, FrameScratch, NetDims,
    SplitMix64, StateDict, Threads, Uniforms, UpdateOut, UpdateScratch, correlation_par,
};

use crate::{AdapterSummary, GpuConfig, GpuEngine, GpuError};

/// What to time.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Input height and width (full resolution, multiples of 4 work best).
    pub height: usize,
    /// Input width.
    pub width: usize,
    /// Edges of the patch graph for the correlation and update modules.
    pub edges: usize,
    /// Frames in the ring the edges point into.
    pub ring: usize,
    /// Patches per frame.
    pub patches: usize,
    /// Timed rounds (the best is kept).
    pub rounds: usize,
    /// CPU threads.
    pub threads: Threads,
    /// Time the CPU backend.
    pub cpu: bool,
    /// Time the GPU backend.
    pub gpu: bool,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            height: 480,
            width: 640,
            edges: 2600,
            ring: 10,
            patches: 96,
            rounds: 3,
            threads: Threads::All,
            cpu: true,
            gpu: true,
        }
    }
}

/// Names of the timed modules, in report order.
pub const MODULES: [&str; 5] = [
    "fnet (right frame)",
    "fnet+inet+scorer (left frame)",
    "correlation",
    "update",
    "corr+update",
];

/// The result of [`run`]: best-round milliseconds per module and backend.
#[derive(Clone, Debug)]
pub struct BenchReport {
    /// Network dimensions timed.
    pub dims: NetDims,
    /// Options used.
    pub options: BenchOptions,
    /// The GPU adapter, when the GPU side ran.
    pub adapter: Option<AdapterSummary>,
    /// Why the GPU side did not run, when it was asked for and failed to start.
    pub gpu_error: Option<String>,
    /// `[cpu, gpu]` milliseconds per entry of [`MODULES`] (`None`: not run).
    pub ms: [[Option<f64>; 2]; 5],
}

impl BenchReport {
    /// Per stereo frame: right fnet + left encoders + correlation and update over the edges.
    pub fn frame_ms(&self, backend: usize) -> Option<f64> {
        Some(self.ms[0][backend]? + self.ms[1][backend]? + self.ms[4][backend]?)
    }
}

/// Random inputs of every timed module for one network and input size (the same for the CPU
/// and GPU sides and for the criterion benches).
pub struct BenchInputs {
    /// A sparse normalised voxel grid `[bins, H, W]`.
    pub voxels: Vec<f32>,
    /// One feature map per ring frame `[dim_fnet, H/4, W/4]`.
    pub fmaps: Vec<Vec<f32>>,
    /// Their correlation pyramids.
    pub pyramids: Vec<CorrPyramid>,
    /// Patch features of every ring frame `[ring·patches, 9, dim_fnet]`.
    pub gmap: Vec<f32>,
    /// Edges (patch, target frame).
    pub edges: Vec<CorrEdge>,
    /// Reprojected patch coordinates per edge `[edges, 2, 3, 3]`, inside the feature map.
    pub coords: Vec<f32>,
    /// Source frame, target frame and patch of each edge.
    pub ii: Vec<i64>,
    /// Target frames.
    pub jj: Vec<i64>,
    /// Patches.
    pub kk: Vec<i64>,
    /// Context features per edge `[edges, dim_inet]`.
    pub inp: Vec<f32>,
    /// Correlation features per edge `[edges, 882]`.
    pub corr: Vec<f32>,
}

impl BenchInputs {
    /// Inputs for `net` at `h`×`w` with `edges` edges over `ring` frames of `patches` patches.
    pub fn random(
        net: &DevoNet,
        h: usize,
        w: usize,
        edges: usize,
        ring: usize,
        patches: usize,
        seed: u64,
    ) -> Result<BenchInputs, GpuError> {
        let dims = net.dims();
        let (fh, fw) = net
            .feature_size(h, w)
            .ok_or_else(|| GpuError::Config(format!("input {h}×{w} is too small")))?;
        let mut r = SplitMix64(seed);
        let mut uniform =
            |n: usize| -> Vec<f32> { (0..n).map(|_| r.next_uniform() as f32 - 0.5).collect() };
        let voxels = uniform(dims.bins * h * w)
            .into_iter()
            .enumerate()
            .map(|(i, x)| if i % 5 == 0 { x * 8.0 } else { 0.0 })
            .collect();
        let cf = dims.dim_fnet;
        let fmaps: Vec<Vec<f32>> = (0..ring).map(|_| uniform(cf * fh * fw)).collect();
        let pyramids = fmaps
            .iter()
            .map(|f| {
                let mut p = CorrPyramid::new(cf, fh, fw);
                p.build(f);
                p
            })
            .collect();
        let npatch = ring * patches;
        let gmap = uniform(npatch * 9 * cf);
        let edge_list: Vec<CorrEdge> = (0..edges)
            .map(|i| CorrEdge {
                patch: (i * 7) % npatch,
                frame: i % ring,
            })
            .collect();
        let coords = uniform(edges * 18)
            .into_iter()
            .enumerate()
            .map(|(i, x)| (x + 0.5) * if (i / 9) % 2 == 0 { fw } else { fh } as f32)
            .collect();
        Ok(BenchInputs {
            voxels,
            ii: edge_list
                .iter()
                .map(|e| (e.patch / patches) as i64)
                .collect(),
            jj: edge_list.iter().map(|e| e.frame as i64).collect(),
            kk: edge_list.iter().map(|e| e.patch as i64).collect(),
            edges: edge_list,
            fmaps,
            pyramids,
            gmap,
            coords,
            inp: uniform(edges * dims.dim_inet),
            corr: uniform(edges * CORR_FEATURES),
        })
    }

    /// Puts the ring's feature maps and patch features on the GPU engine.
    pub fn load_into(&self, gpu: &mut GpuEngine) -> Result<(), GpuError> {
        for (i, f) in self.fmaps.iter().enumerate() {
            gpu.load_fmap(i, f)?;
        }
        gpu.load_patches(0, &self.gmap)
    }
}

/// Times the network of `weights` (or random weights of `dims`) on the backends `opts` asks for.
pub fn run(
    weights: Option<&StateDict>,
    dims: NetDims,
    opts: &BenchOptions,
) -> Result<BenchReport, GpuError> {
    let (h, w) = (opts.height, opts.width);
    let random;
    let sd = match weights {
        Some(sd) => sd,
        None => {
            random = StateDict::random(dims, 7);
            &random
        }
    };
    let net = DevoNet::from_state_dict(sd).map_err(|e| GpuError::Weights(e.to_string()))?;
    let dims = net.dims();
    let (edges_n, ring, patches) = (opts.edges.max(1), opts.ring.max(1), opts.patches.max(1));
    let npatch = ring * patches;
    let (mut gpu, gpu_error) = if opts.gpu {
        let cfg = GpuConfig {
            height: h,
            width: w,
            ring,
            max_patches: npatch,
            max_new_patches: patches,
            max_edges: edges_n,
        };
        match GpuEngine::new(sd, cfg) {
            Ok(g) => (Some(g), None),
            Err(e) => (None, Some(e.to_string())),
        }
    } else {
        (None, None)
    };

    let inputs = BenchInputs::random(&net, h, w, edges_n, ring, patches, 3)?;
    if let Some(g) = gpu.as_mut() {
        inputs.load_into(g)?;
    }
    let BenchInputs {
        voxels: v,
        pyramids: pyrs,
        gmap,
        edges,
        coords,
        ii,
        jj,
        kk,
        inp,
        corr,
        ..
    } = &inputs;
    let refs: Vec<&CorrPyramid> = pyrs.iter().collect();
    let edg = Edges { ii, jj, kk };
    let d = dims.dim_inet;
    let mut fs = FrameScratch::new(opts.threads);
    let mut feats = FrameFeatures::default();
    let mut fmap = Vec::new();
    let mut scores = Vec::new();
    let mut cout = vec![0.0; edges_n * CORR_FEATURES];
    let mut hidden = vec![0.0; edges_n * d];
    let (mut delta, mut weight) = (vec![0.0; 2 * edges_n], vec![0.0; 2 * edges_n]);
    let mut us = UpdateScratch::new(edges_n, d, opts.threads);

    fn time(f: impl FnOnce() -> Result<(), GpuError>) -> Result<f64, GpuError> {
        let t = Instant::now();
        f()?;
        Ok(t.elapsed().as_secs_f64() * 1e3)
    }
    let mut best = [[f64::INFINITY; 2]; 5];
    for round in 0..=opts.rounds.max(1) {
        let mut t = [[f64::NAN; 2]; 5];
        if opts.cpu {
            t[0][0] = time(|| Ok(net.run_fnet(v, h, w, &mut fs, &mut fmap)?))?;
            t[1][0] = time(|| Ok(net.encode(v, h, w, true, &mut fs, &mut feats)?))?;
            t[2][0] = time(|| {
                correlation_par(gmap, &refs, edges, coords, &mut cout, opts.threads);
                Ok(())
            })?;
            t[3][0] = time(|| {
                hidden.fill(0.0);
                let out = UpdateOut {
                    delta: &mut delta,
                    weight: &mut weight,
                };
                Ok(net
                    .update()
                    .forward(&mut hidden, inp, corr, edg, out, &mut us)?)
            })?;
            t[4][0] = time(|| {
                hidden.fill(0.0);
                correlation_par(gmap, &refs, edges, coords, &mut cout, opts.threads);
                let out = UpdateOut {
                    delta: &mut delta,
                    weight: &mut weight,
                };
                Ok(net
                    .update()
                    .forward(&mut hidden, inp, &cout, edg, out, &mut us)?)
            })?;
        }
        if let Some(g) = gpu.as_mut() {
            t[0][1] = time(|| g.encode_frame(v, false, 0, &mut scores))?;
            t[1][1] = time(|| g.encode_frame(v, true, 0, &mut scores))?;
            t[2][1] = time(|| g.correlation(edges, coords, &mut cout))?;
            t[3][1] = time(|| {
                hidden.fill(0.0);
                g.update(&mut hidden, inp, corr, edg, &mut delta, &mut weight)
            })?;
            t[4][1] = time(|| {
                hidden.fill(0.0);
                g.correlate_and_update(
                    &mut hidden,
                    inp,
                    edges,
                    coords,
                    edg,
                    &mut delta,
                    &mut weight,
                )
            })?;
        }
        if round > 0 {
            for (b, t) in best.iter_mut().zip(t) {
                for k in 0..2 {
                    if t[k].is_finite() {
                        b[k] = b[k].min(t[k]);
                    }
                }
            }
        }
    }
    let ms = best.map(|b| b.map(|x| x.is_finite().then_some(x)));
    Ok(BenchReport {
        dims,
        options: opts.clone(),
        adapter: gpu.as_ref().map(|g| g.adapter().clone()),
        gpu_error,
        ms,
    })
}
