//! [`GpuEngine`]: the DEVO network on a wgpu device, with the feature pyramids of a ring of frames
//! and the patch features kept on the device.

use pipeline::net::{
    CORR_FEATURES, CorrEdge, DevoNet, Edges, FrameFeatures, NetDims, NetError, StateDict, neighbors,
};

use crate::GpuError;
use crate::ctx::{AdapterSummary, Gpu, K, Precision, Step, Traffic, grid};
use crate::weights::{ConvW, EncoderW, LinW, LnW, NetW};
use pipeline::net::{f16_to_f32, f32_to_f16};
use pipeline::track::{FRESH_STATE, StereoBest};

/// Sizes the engine allocates for, once, at construction.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct GpuConfig {
    /// Voxel-grid height the encoders run at.
    pub height: usize,
    /// Voxel-grid width.
    pub width: usize,
    /// Frames whose correlation pyramids stay on the device (the tracker's ring, 32 in DEVO).
    pub ring: usize,
    /// Patch features kept on the device (`ring · patches per frame` in the tracker).
    pub max_patches: usize,
    /// Patches extracted per [`GpuEngine::patchify`] call at most.
    pub max_new_patches: usize,
    /// Edges of one update / correlation call to allocate for (grows once if exceeded).
    pub max_edges: usize,
}

impl GpuConfig {
    /// The DEVO tracker's sizes for an `height × width` input: a 32-frame ring of 96 patches each
    /// and up to 4,096 edges per call.
    pub fn tracker(height: usize, width: usize) -> GpuConfig {
        GpuConfig {
            height,
            width,
            ring: 32,
            max_patches: 32 * 96,
            max_new_patches: 96,
            max_edges: 4096,
        }
    }
}

/// One block-matching search ([`GpuEngine::block_match_scores`]): the centre feature of patch
/// `patch` of the store against ring slot `frame`, at `(centre[0] − offset, centre[1])` for every
/// offset of the call (¼-res px, level 1, bilinear, zero padding).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct BmSearch {
    /// Patch of the device's patch store.
    pub patch: usize,
    /// Ring slot whose level-1 map is searched.
    pub frame: usize,
    /// The patch centre (¼-res px).
    pub centre: [f32; 2],
}

/// A voxel value as the fp16 engine stores it before rounding: clamped to fp16's finite range
/// (±65,504), so an outlier saturates instead of turning into an infinity; NaN stays NaN.
/// The stored value is `f16_to_f32(f32_to_f16(voxel_f16_range(x)))`.
pub fn voxel_f16_range(x: f32) -> f32 {
    x.clamp(-65_504.0, 65_504.0)
}

fn p16(v: &[u32]) -> [u32; 16] {
    let mut p = [0u32; 16];
    p[..v.len()].copy_from_slice(v);
    p
}

/// Encoder scratch buffers.
struct EncBufs {
    half: [wgpu::Buffer; 3],
    quarter: [wgpu::Buffer; 3],
    stats: [wgpu::Buffer; 3],
    dummy: wgpu::Buffer,
}

/// Records the dispatches of one encoder pass (fixed sizes, so everything is made once).
struct Plan<'a> {
    gpu: &'a Gpu,
    steps: Vec<Step>,
    /// The voxel grid: convolutions reading it use [`K::ConvV`] (its element type is the
    /// correlation data's, f16 or f32).
    voxels: &'a wgpu::Buffer,
}

impl Plan<'_> {
    #[allow(clippy::too_many_arguments)]
    fn conv(
        &mut self,
        c: &ConvW,
        x: &wgpu::Buffer,
        h: usize,
        w: usize,
        y: &wgpu::Buffer,
        relu: bool,
    ) -> (usize, usize) {
        let (ho, wo) = c.out_size(h, w);
        let p = p16(&[
            c.cin as u32,
            h as u32,
            w as u32,
            c.cout as u32,
            ho as u32,
            wo as u32,
            c.k as u32,
            c.stride as u32,
            c.pad as u32,
            relu as u32,
            0,
            0,
        ]);
        let wg = ((ho * wo).div_ceil(64) as u32, c.cout.div_ceil(64) as u32, 1);
        let k = if std::ptr::eq(x, self.voxels) {
            K::ConvV
        } else {
            K::Conv
        };
        self.steps
            .push(self.gpu.step(k, p, &[x, &c.w, &c.b, y], wg));
        (ho, wo)
    }

    fn stats(&mut self, x: &wgpu::Buffer, c: usize, plane: usize, st: &wgpu::Buffer) {
        let p = p16(&[plane as u32, 0]);
        self.steps
            .push(self.gpu.step(K::InormStats, p, &[x, st], (c as u32, 1, 1)));
    }

    fn norm_relu(&mut self, x: &wgpu::Buffer, c: usize, plane: usize, st: &wgpu::Buffer) {
        let p = p16(&[plane as u32, (c * plane) as u32]);
        self.steps.push(
            self.gpu
                .step(K::NormRelu, p, &[st, x], grid(c * plane, 256)),
        );
    }

    #[allow(clippy::too_many_arguments)]
    fn residual(
        &mut self,
        y: &wgpu::Buffer,
        s: &wgpu::Buffer,
        c: usize,
        plane: usize,
        ys: Option<&wgpu::Buffer>,
        ss: Option<&wgpu::Buffer>,
        dummy: &wgpu::Buffer,
    ) {
        let p = p16(&[
            plane as u32,
            (c * plane) as u32,
            ys.is_some() as u32,
            ss.is_some() as u32,
        ]);
        let bufs = [s, ys.unwrap_or(dummy), ss.unwrap_or(dummy), y];
        self.steps
            .push(self.gpu.step(K::Residual, p, &bufs, grid(c * plane, 256)));
    }

    /// The encoder of `pipeline::net` (same order of operations), `x` → `out`.
    fn encoder(
        &mut self,
        e: &EncoderW,
        x: &wgpu::Buffer,
        h: usize,
        w: usize,
        out: &wgpu::Buffer,
        b: &EncBufs,
    ) {
        let inst = e.instance_norm;
        let [a0, b0, c0] = &b.half;
        let [st1, st2, st3] = &b.stats;
        let (mut a, bb, mut c) = (a0, b0, c0);
        let (h2, w2) = self.conv(&e.conv1, x, h, w, a, !inst);
        let c1 = e.conv1.cout;
        if inst {
            self.stats(a, c1, h2 * w2, st1);
            self.norm_relu(a, c1, h2 * w2, st1);
        }
        for blk in &e.layer1 {
            self.conv(&blk.conv1, a, h2, w2, bb, !inst);
            if inst {
                self.stats(bb, c1, h2 * w2, st1);
                self.norm_relu(bb, c1, h2 * w2, st1);
            }
            self.conv(&blk.conv2, bb, h2, w2, c, false);
            if inst {
                self.stats(c, c1, h2 * w2, st2);
            }
            self.residual(c, a, c1, h2 * w2, inst.then_some(st2), None, &b.dummy);
            std::mem::swap(&mut a, &mut c);
        }
        let [p, q, r] = &b.quarter;
        let blk = &e.layer2[0];
        let c2 = blk.conv1.cout;
        let (h4, w4) = self.conv(&blk.conv1, a, h2, w2, p, !inst);
        let plane = h4 * w4;
        if inst {
            self.stats(p, c2, plane, st1);
            self.norm_relu(p, c2, plane, st1);
        }
        self.conv(&blk.conv2, p, h4, w4, q, false);
        if inst {
            self.stats(q, c2, plane, st2);
        }
        let down = blk.down.as_ref().expect("layer2.0 has a downsample");
        self.conv(down, a, h2, w2, r, false);
        if inst {
            self.stats(r, c2, plane, st3);
        }
        self.residual(
            q,
            r,
            c2,
            plane,
            inst.then_some(st2),
            inst.then_some(st3),
            &b.dummy,
        );
        let blk = &e.layer2[1];
        self.conv(&blk.conv1, q, h4, w4, r, !inst);
        if inst {
            self.stats(r, c2, plane, st1);
            self.norm_relu(r, c2, plane, st1);
        }
        self.conv(&blk.conv2, r, h4, w4, p, false);
        if inst {
            self.stats(p, c2, plane, st2);
        }
        self.residual(p, q, c2, plane, inst.then_some(st2), None, &b.dummy);
        self.conv(&e.conv2, p, h4, w4, out, false);
    }
}

/// Device buffers and dispatches of the update operator and the correlation, sized for
/// `max_edges` edges.
struct UpdateRes {
    max_edges: usize,
    net: wgpu::Buffer,
    inp: wgpu::Buffer,
    corr: wgpu::Buffer,
    /// Intermediates, referenced only by the steps' bind groups.
    _keep: [wgpu::Buffer; 5],
    heads: wgpu::Buffer,
    idx: [wgpu::Buffer; 2],
    order: [wgpu::Buffer; 2],
    start: [wgpu::Buffer; 2],
    group_of: [wgpu::Buffer; 2],
    edges: wgpu::Buffer,
    coords: wgpu::Buffer,
    r0: wgpu::Buffer,
    /// `[E]`: the centre pixel of each `r0` row (stereo scores), picked by `r0_centre_step`
    /// through the fixed index buffer `r0_centre_idx` (`9e + 4`, written once).
    r0_centre: wgpu::Buffer,
    _r0_centre_idx: wgpu::Buffer,
    r0_centre_step: Step,
    steps: Vec<Step>,
    kinds: Vec<Kind>,
    corr_step: Step,
    r0_step: Step,
    /// Per edge, the row of the device's context store that is its `inp` row
    /// ([`GpuEngine::correlate_and_update_resident`]).
    inp_idx: wgpu::Buffer,
    inp_step: Step,
    staging: wgpu::Buffer,
}

/// Device buffers of block matching with device-generated candidates, for up to `patches`
/// searches of `cands` candidates each (remade larger when a call needs more).
struct BmRes {
    patches: usize,
    cands: usize,
    /// `[P][4]` u32: patch, ring slot, centre x and y bits.
    bm: wgpu::Buffer,
    offsets: wgpu::Buffer,
    /// `[P][n]` scores; they stay on the device when only the reduction is read.
    scores: wgpu::Buffer,
    /// `[P][4]` u32: winner and the bits of its and its neighbours' scores.
    best: wgpu::Buffer,
    scores_step: Step,
    best_step: Step,
    staging: wgpu::Buffer,
    /// The offsets on the device (an unchanged list is not uploaded again).
    sent_offsets: Vec<f32>,
}

impl BmRes {
    fn new(
        gpu: &Gpu,
        patches: usize,
        cands: usize,
        store: &wgpu::Buffer,
        l1: &wgpu::Buffer,
    ) -> Result<BmRes, GpuError> {
        let bm = gpu.buf("bm searches", 4 * patches, None)?;
        let offsets = gpu.buf("bm offsets", cands, None)?;
        let scores = gpu.buf("bm scores", patches * cands, None)?;
        let best = gpu.buf("bm best", 4 * patches, None)?;
        let z = [0u32; 16];
        let scores_step = gpu.step(
            K::BmScores,
            z,
            &[store, l1, &bm, &offsets, &scores],
            (0, 0, 0),
        );
        let best_step = gpu.step(K::BmBest, z, &[&scores, &best], (0, 0, 0));
        Ok(BmRes {
            patches,
            cands,
            bm,
            offsets,
            scores,
            best,
            scores_step,
            best_step,
            staging: gpu.staging((patches * cands).max(4 * patches)),
            sent_offsets: Vec::with_capacity(cands),
        })
    }
}

/// What each update step's parameters depend on.
#[derive(Copy, Clone)]
enum Rows {
    Edges,
    Groups(usize),
}

/// Host-side scratch of the update operator (index arrays), sized for `max_edges`.
#[derive(Default)]
struct HostScratch {
    ix: Vec<i32>,
    jx: Vec<i32>,
    order: Vec<u32>,
    order_g: [Vec<u32>; 2],
    start: [Vec<u32>; 2],
    group_of: [Vec<u32>; 2],
    edges: Vec<u32>,
    inp_idx: Vec<i32>,
    heads: Vec<f32>,
    /// A state remap's row map, as the gather kernel reads it (`−1` = fresh row).
    state_map: Vec<i32>,
    /// fp16 bits of patches on their way to or from the device store.
    half: Vec<u16>,
    /// Block-matching searches as the kernel reads them (`[P][4]`), and the per-patch results.
    bm_words: Vec<u32>,
    bm_out: Vec<u32>,
}

/// The DEVO network on a wgpu device.
///
/// Per frame only the voxel grid goes up and the score map comes down; the correlation pyramids
/// of the last [`GpuConfig::ring`] frames and the patch features stay on the device. Every buffer
/// and dispatch is made at construction (the update operator's grow once if a call has more edges
/// than [`GpuConfig::max_edges`]).
pub struct GpuEngine {
    gpu: Gpu,
    cfg: GpuConfig,
    dims: NetDims,
    w: NetW,
    fh: usize,
    fw: usize,
    sh: usize,
    sw: usize,
    voxels: wgpu::Buffer,
    fmap: wgpu::Buffer,
    imap: wgpu::Buffer,
    scores: wgpu::Buffer,
    ring_l1: wgpu::Buffer,
    ring_l2: wgpu::Buffer,
    patches: wgpu::Buffer,
    ipatch: wgpu::Buffer,
    centres: wgpu::Buffer,
    fnet_steps: Vec<Step>,
    inet_steps: Vec<Step>,
    scorer_steps: Vec<Step>,
    pyr_steps: Vec<[Step; 2]>,
    patch_g: Step,
    patch_i: Step,
    staging: wgpu::Buffer,
    upd: UpdateRes,
    /// Block matching with device-generated candidates (made at the first call).
    bm: Option<BmRes>,
    /// The last [`GpuEngine::correlate_and_update_with`] call whose edge arrays, coordinates and
    /// step sizes are still in the update buffers: its edge count and whether it gathered the
    /// context rows on the device ([`GpuEngine::repeat_update`]).
    last_update: Option<(usize, bool)>,
    banks: Vec<StateBank>,
    host: HostScratch,
    _enc: EncBufs,
    _scorer_bufs: [wgpu::Buffer; 4],
}

impl GpuEngine {
    /// Opens the first suitable GPU adapter and uploads the network of `sd` (validated by
    /// [`DevoNet::from_state_dict`], so the same files load and fail the same way on both
    /// backends). Never panics: no adapter, a device failure or a size past the device's limits
    /// is a [`GpuError`]. The correlation data's precision comes from `SDEVO_GPU_CORR`
    /// ([`Precision::from_env`]; fp32 when unset).
    pub fn new(sd: &StateDict, cfg: GpuConfig) -> Result<GpuEngine, GpuError> {
        Self::with_precision(sd, cfg, Precision::from_env()?)
    }

    /// [`GpuEngine::new`] with the correlation data's precision given: the ring's pyramid levels,
    /// the patch store and the voxel grid in fp16 ([`Precision::Fp16`], or [`Precision::Auto`]
    /// on an adapter with `shader-f16`; voxels are clamped by [`voxel_f16_range`] and rounded to
    /// nearest on the host, the first convolutions widen them to f32) or fp32;
    /// [`GpuEngine::corr_precision`] says which one runs.
    pub fn with_precision(
        sd: &StateDict,
        cfg: GpuConfig,
        precision: Precision,
    ) -> Result<GpuEngine, GpuError> {
        let net = DevoNet::from_state_dict(sd).map_err(|e| GpuError::Weights(e.to_string()))?;
        let dims = net.dims();
        let (h, w) = (cfg.height, cfg.width);
        let (fh, fw) = net
            .feature_size(h, w)
            .ok_or(GpuError::Net(NetError::InputTooSmall { h, w }))?;
        let (sh, sw) = net
            .score_size(h, w)
            .ok_or(GpuError::Net(NetError::InputTooSmall { h, w }))?;
        if cfg.ring == 0 || cfg.max_patches == 0 || cfg.max_new_patches == 0 {
            return Err(GpuError::Config(
                "ring, max_patches and max_new_patches must be positive".into(),
            ));
        }
        let gpu = Gpu::new(precision)?;
        let wts = NetW::upload(&gpu, sd, dims)?;
        let cf = dims.dim_fnet;
        let ci = dims.dim_inet;
        let (h2, w2) = wts.fnet.conv1.out_size(h, w);
        let half = dims.dim * h2 * w2;
        let quarter = 2 * dims.dim * fh * fw;
        let cmax = (2 * dims.dim).max(dims.dim);
        let enc = EncBufs {
            half: [
                gpu.buf("half0", half, None)?,
                gpu.buf("half1", half, None)?,
                gpu.buf("half2", half, None)?,
            ],
            quarter: [
                gpu.buf("q0", quarter, None)?,
                gpu.buf("q1", quarter, None)?,
                gpu.buf("q2", quarter, None)?,
            ],
            stats: [
                gpu.buf("st1", 2 * cmax, None)?,
                gpu.buf("st2", 2 * cmax, None)?,
                gpu.buf("st3", 2 * cmax, None)?,
            ],
            dummy: gpu.buf("dummy", 2, None)?,
        };
        let voxels = gpu.corr_buf("voxels", dims.bins * h * w)?;
        let fmap = gpu.buf("fmap", cf * fh * fw, None)?;
        let imap = gpu.buf("imap", ci * fh * fw, None)?;
        let scores = gpu.buf("scores", sh * sw, None)?;
        let l1 = fh * fw * cf;
        let l2 = (fh / 4) * (fw / 4) * cf;
        let ring_l1 = gpu.corr_buf("ring level 1", cfg.ring * l1)?;
        let ring_l2 = gpu.corr_buf("ring level 2", cfg.ring * l2)?;
        let patches = gpu.corr_buf("patch features", cfg.max_patches * 9 * cf)?;
        let ipatch = gpu.buf("context patches", cfg.max_patches * ci, None)?;
        let centres = gpu.buf("centres", 2 * cfg.max_new_patches, None)?;

        let mut plan = Plan {
            gpu: &gpu,
            steps: Vec::new(),
            voxels: &voxels,
        };
        plan.encoder(&wts.fnet, &voxels, h, w, &fmap, &enc);
        let fnet_steps = std::mem::take(&mut plan.steps);
        plan.encoder(&wts.inet, &voxels, h, w, &imap, &enc);
        let inet_steps = std::mem::take(&mut plan.steps);
        let mut sizes = [(0, 0); 4];
        let (mut hh, mut ww) = (h, w);
        for (i, c) in wts.scorer.iter().enumerate() {
            (hh, ww) = c.out_size(hh, ww);
            sizes[i] = (hh, ww);
        }
        let sb = |i: usize| gpu.buf("scorer", wts.scorer[i].cout * sizes[i].0 * sizes[i].1, None);
        let scorer_bufs = [sb(0)?, sb(1)?, sb(2)?, sb(3)?];
        let (mut ih, mut iw) = (h, w);
        for i in 0..4 {
            let input = if i == 0 { &voxels } else { &scorer_bufs[i - 1] };
            (ih, iw) = plan.conv(&wts.scorer[i], input, ih, iw, &scorer_bufs[i], i < 3);
        }
        let pool = p16(&[ih as u32, iw as u32, sh as u32, sw as u32]);
        plan.steps.push(gpu.step(
            K::MaxpoolSigmoid,
            pool,
            &[&scorer_bufs[3], &scores],
            grid(sh * sw, 64),
        ));
        let scorer_steps = std::mem::take(&mut plan.steps);
        let mut pyr_steps = Vec::with_capacity(cfg.ring);
        for s in 0..cfg.ring {
            let a = gpu.step(
                K::PyrL1,
                p16(&[cf as u32, fh as u32, fw as u32, (s * l1) as u32]),
                &[&fmap, &ring_l1],
                grid(l1, 256),
            );
            let b = gpu.step(
                K::PyrL2,
                p16(&[
                    cf as u32,
                    fh as u32,
                    fw as u32,
                    (s * l1) as u32,
                    (s * l2) as u32,
                ]),
                &[&ring_l1, &ring_l2],
                grid(l2, 256),
            );
            pyr_steps.push([a, b]);
        }
        let patch_g = gpu.step(
            K::PatchifyG,
            [0; 16],
            &[&ring_l1, &centres, &patches],
            (0, 0, 0),
        );
        let patch_i = gpu.step(K::Patchify, [0; 16], &[&imap, &centres, &ipatch], (0, 0, 0));
        let read_n = (ci * fh * fw)
            .max(cf * fh * fw + ci * fh * fw + sh * sw)
            .max(cfg.max_patches * 9 * cf)
            .max(cfg.max_patches * ci);
        let staging = gpu.staging(read_n);
        let upd = UpdateRes::new(
            &gpu,
            &wts,
            dims,
            cfg.max_edges.max(1),
            &patches,
            &ring_l1,
            &ring_l2,
            &ipatch,
        )?;
        gpu.check("building the engine")?;
        let mut e = GpuEngine {
            gpu,
            cfg,
            dims,
            w: wts,
            fh,
            fw,
            sh,
            sw,
            voxels,
            fmap,
            imap,
            scores,
            ring_l1,
            ring_l2,
            patches,
            ipatch,
            centres,
            fnet_steps,
            inet_steps,
            scorer_steps,
            pyr_steps,
            patch_g,
            patch_i,
            staging,
            upd,
            bm: None,
            last_update: None,
            banks: Vec::new(),
            host: HostScratch::default(),
            _enc: enc,
            _scorer_bufs: scorer_bufs,
        };
        e.host.reserve(e.upd.max_edges);
        Ok(e)
    }

    /// The adapter this engine runs on.
    pub fn adapter(&self) -> &AdapterSummary {
        &self.gpu.summary
    }

    /// The precision the correlation data runs in: [`Precision::Fp16`] or [`Precision::Fp32`]
    /// (never `Auto`: that is resolved when the engine opens the device).
    pub fn corr_precision(&self) -> Precision {
        if self.gpu.corr_f16 {
            Precision::Fp16
        } else {
            Precision::Fp32
        }
    }

    /// Device bytes of the correlation data: the ring's two pyramid levels and the patch store.
    pub fn corr_bytes(&self) -> u64 {
        self.ring_l1.size() + self.ring_l2.size() + self.patches.size()
    }

    /// Network sizes.
    pub fn dims(&self) -> NetDims {
        self.dims
    }

    /// The configuration the buffers were made for.
    pub fn config(&self) -> GpuConfig {
        self.cfg
    }

    /// Feature-grid size `(h/4, w/4)`.
    pub fn feature_size(&self) -> (usize, usize) {
        (self.fh, self.fw)
    }

    /// Score-map size.
    pub fn score_size(&self) -> (usize, usize) {
        (self.sh, self.sw)
    }

    fn check_input(&self, voxels: &[f32], h: usize, w: usize) -> Result<(), GpuError> {
        if (h, w) != (self.cfg.height, self.cfg.width) {
            return Err(GpuError::Config(format!(
                "input {h}×{w}, but the engine was built for {}×{}",
                self.cfg.height, self.cfg.width
            )));
        }
        let need = self.dims.bins * h * w;
        if voxels.len() != need {
            return Err(GpuError::Net(NetError::InputShape {
                expected: vec![self.dims.bins, h, w],
                len: voxels.len(),
            }));
        }
        Ok(())
    }

    fn check_slot(&self, slot: usize) -> Result<(), GpuError> {
        if slot >= self.cfg.ring {
            return Err(GpuError::Config(format!(
                "ring slot {slot} ≥ ring size {}",
                self.cfg.ring
            )));
        }
        Ok(())
    }

    /// Runs the encoders on one normalised voxel grid (`[bins][h][w]`, the configured size) and
    /// keeps the result on the device: fnet's correlation pyramid goes into ring slot `slot`;
    /// for the left camera (`left = true`) inet's context map is kept for the next
    /// [`GpuEngine::patchify`] and the sigmoid score map is read back into `scores`
    /// (`[sh][sw]`, resized only when empty or of another size). The right camera runs fnet only.
    pub fn encode_frame(
        &mut self,
        voxels: &[f32],
        left: bool,
        slot: usize,
        scores: &mut Vec<f32>,
    ) -> Result<(), GpuError> {
        self.check_input(voxels, self.cfg.height, self.cfg.width)?;
        self.check_slot(slot)?;
        if self.gpu.corr_f16 {
            // Half the bytes of the largest per-frame upload; the convolutions widen to f32.
            let mut half = std::mem::take(&mut self.host.half);
            half.clear();
            half.extend(voxels.iter().map(|&x| f32_to_f16(voxel_f16_range(x))));
            if half.len() % 2 == 1 {
                half.push(0);
            }
            self.gpu
                .upload(&self.voxels, 0, bytemuck::cast_slice(&half));
            self.host.half = half;
        } else {
            self.gpu
                .upload(&self.voxels, 0, bytemuck::cast_slice(voxels));
        }
        let mut enc = self.gpu.encoder();
        let extra: &[Step] = if left { &self.inet_steps } else { &[] };
        let scorer: &[Step] = if left { &self.scorer_steps } else { &[] };
        let steps = self
            .fnet_steps
            .iter()
            .chain(&self.pyr_steps[slot])
            .chain(extra)
            .chain(scorer);
        self.gpu.record(&mut enc, steps);
        if left {
            scores.resize(self.sh * self.sw, 0.0);
            self.gpu.finish_read(
                enc,
                &self.staging,
                &mut [(&self.scores, 0, &mut scores[..])],
                "encoding a frame",
            )
        } else {
            scores.clear();
            self.gpu.finish(enc, "encoding a frame")
        }
    }

    /// [`DevoNet::encode`] on the device: the same inputs and outputs (`fmap`, `imap`, `scores`
    /// read back into `out`); the pyramid of the frame lands in ring slot 0.
    pub fn encode(
        &mut self,
        voxels: &[f32],
        h: usize,
        w: usize,
        left: bool,
        out: &mut FrameFeatures,
    ) -> Result<(), GpuError> {
        self.check_input(voxels, h, w)?;
        let mut scores = std::mem::take(&mut out.scores);
        self.encode_frame(voxels, left, 0, &mut scores)?;
        out.scores = scores;
        out.h = self.fh;
        out.w = self.fw;
        let (nf, ni) = (
            self.dims.dim_fnet * self.fh * self.fw,
            self.dims.dim_inet * self.fh * self.fw,
        );
        out.fmap.resize(nf, 0.0);
        if left {
            out.imap.resize(ni, 0.0);
            out.sh = self.sh;
            out.sw = self.sw;
            let enc = self.gpu.encoder();
            self.gpu.finish_read(
                enc,
                &self.staging,
                &mut [
                    (&self.fmap, 0, &mut out.fmap[..]),
                    (&self.imap, 0, &mut out.imap[..]),
                ],
                "reading features",
            )
        } else {
            out.imap.clear();
            out.sh = 0;
            out.sw = 0;
            let enc = self.gpu.encoder();
            self.gpu.finish_read(
                enc,
                &self.staging,
                &mut [(&self.fmap, 0, &mut out.fmap[..])],
                "reading features",
            )
        }
    }

    /// Loads a host feature map (`[dim_fnet][h/4][w/4]`, e.g. from the CPU backend) into ring slot
    /// `slot`, building its pyramid on the device.
    pub fn load_fmap(&mut self, slot: usize, fmap: &[f32]) -> Result<(), GpuError> {
        self.check_slot(slot)?;
        let n = self.dims.dim_fnet * self.fh * self.fw;
        if fmap.len() != n {
            return Err(GpuError::Net(NetError::InputShape {
                expected: vec![self.dims.dim_fnet, self.fh, self.fw],
                len: fmap.len(),
            }));
        }
        self.gpu.upload(&self.fmap, 0, bytemuck::cast_slice(fmap));
        let mut enc = self.gpu.encoder();
        self.gpu.record(&mut enc, &self.pyr_steps[slot]);
        self.gpu.finish(enc, "building a pyramid")
    }

    /// Loads a host context map (`[dim_inet][h/4][w/4]`) as the one [`GpuEngine::patchify`] reads.
    pub fn load_imap(&mut self, imap: &[f32]) -> Result<(), GpuError> {
        let n = self.dims.dim_inet * self.fh * self.fw;
        if imap.len() != n {
            return Err(GpuError::Net(NetError::InputShape {
                expected: vec![self.dims.dim_inet, self.fh, self.fw],
                len: imap.len(),
            }));
        }
        self.gpu.upload(&self.imap, 0, bytemuck::cast_slice(imap));
        Ok(())
    }

    /// Patch extraction (network.md §5) for the frame in ring slot `slot` at `centres`
    /// (feature-grid `(x, y)`, as [`PatchSelector`](pipeline::net::PatchSelector) gives them):
    /// the 3×3 matching patches stay on the device as patches `first..first + M` (channel-last,
    /// what the correlation reads), the 1×1 context patches of the last left frame come back in
    /// `ipatch` (`[M][dim_inet]`, the update operator's `inp` rows).
    pub fn patchify(
        &mut self,
        slot: usize,
        centres: &[[f32; 2]],
        first: usize,
        ipatch: &mut [f32],
    ) -> Result<(), GpuError> {
        self.patchify_into(slot, centres, first, Some(ipatch))
    }

    /// [`GpuEngine::patchify`] without the read-back: the context rows stay in the device's
    /// context store as rows `first..first + M`, where
    /// [`GpuEngine::correlate_and_update_resident`] gathers them.
    pub fn patchify_resident(
        &mut self,
        slot: usize,
        centres: &[[f32; 2]],
        first: usize,
    ) -> Result<(), GpuError> {
        self.patchify_into(slot, centres, first, None)
    }

    fn patchify_into(
        &mut self,
        slot: usize,
        centres: &[[f32; 2]],
        first: usize,
        ipatch: Option<&mut [f32]>,
    ) -> Result<(), GpuError> {
        self.check_slot(slot)?;
        let m = centres.len();
        let (cf, ci) = (self.dims.dim_fnet, self.dims.dim_inet);
        if m > self.cfg.max_new_patches || first + m > self.cfg.max_patches {
            return Err(GpuError::Config(format!(
                "patches {first}..{} exceed the store ({} patches, {} per call)",
                first + m,
                self.cfg.max_patches,
                self.cfg.max_new_patches
            )));
        }
        if let Some(ip) = &ipatch
            && ip.len() != m * ci
        {
            return Err(GpuError::Net(NetError::EdgeShape {
                what: "ipatch",
                len: ip.len(),
                edges: m,
                per_edge: ci,
            }));
        }
        if m == 0 {
            return Ok(());
        }
        self.gpu
            .upload(&self.centres, 0, bytemuck::cast_slice(centres));
        let l1 = self.fh * self.fw * cf;
        let (h, w) = (self.fh as u32, self.fw as u32);
        self.gpu.set(
            &mut self.patch_g,
            p16(&[
                cf as u32,
                h,
                w,
                1,
                m as u32,
                1,
                1,
                (slot * l1) as u32,
                (first * 9 * cf) as u32,
            ]),
            grid(m * 9 * cf, 256),
        );
        self.gpu.set(
            &mut self.patch_i,
            p16(&[ci as u32, h, w, 0, m as u32, 0, 0, 0, (first * ci) as u32]),
            grid(m * ci, 256),
        );
        let mut enc = self.gpu.encoder();
        self.gpu.record(&mut enc, [&self.patch_g, &self.patch_i]);
        match ipatch {
            Some(ip) => self.gpu.finish_read(
                enc,
                &self.staging,
                &mut [(&self.ipatch, first * ci, ip)],
                "extracting patches",
            ),
            None => self.gpu.finish(enc, "extracting patches"),
        }
    }

    /// Reads patches `first..first + n` of the device store back (`[n][3][3][dim_fnet]`, the
    /// layout of [`patchify`](pipeline::net::patchify) with `channel_last = true`).
    pub fn read_patches(&mut self, first: usize, out: &mut [f32]) -> Result<(), GpuError> {
        let per = 9 * self.dims.dim_fnet;
        if !out.len().is_multiple_of(per) || first * per + out.len() > self.cfg.max_patches * per {
            return Err(GpuError::Config("patch range past the store".into()));
        }
        let enc = self.gpu.encoder();
        if !self.gpu.corr_f16 {
            return self.gpu.finish_read(
                enc,
                &self.staging,
                &mut [(&self.patches, first * per, out)],
                "reading patches",
            );
        }
        if !(first * per).is_multiple_of(2) || !out.len().is_multiple_of(2) {
            return Err(GpuError::Config(format!(
                "fp16 patch read at {} values: offsets and lengths must be even",
                first * per
            )));
        }
        let mut half = std::mem::take(&mut self.host.half);
        half.resize(out.len(), 0);
        let r = self.gpu.finish_read(
            enc,
            &self.staging,
            &mut [(&self.patches, first * per, &mut half[..])],
            "reading patches",
        );
        for (o, &h) in out.iter_mut().zip(&half) {
            *o = f16_to_f32(h);
        }
        self.host.half = half;
        r
    }

    /// Writes host patches (`[n][3][3][dim_fnet]`) into the store at `first`.
    pub fn load_patches(&mut self, first: usize, patches: &[f32]) -> Result<(), GpuError> {
        let per = 9 * self.dims.dim_fnet;
        if !patches.len().is_multiple_of(per)
            || first * per + patches.len() > self.cfg.max_patches * per
        {
            return Err(GpuError::Config("patch range past the store".into()));
        }
        if !self.gpu.corr_f16 {
            self.gpu.upload(
                &self.patches,
                (first * per * 4) as u64,
                bytemuck::cast_slice(patches),
            );
            return Ok(());
        }
        if !(first * per).is_multiple_of(2) || !patches.len().is_multiple_of(2) {
            return Err(GpuError::Config(format!(
                "fp16 patch load at {} values: offsets and lengths must be even",
                first * per
            )));
        }
        let mut half = std::mem::take(&mut self.host.half);
        half.clear();
        half.extend(patches.iter().map(|&x| f32_to_f16(x)));
        self.gpu.upload(
            &self.patches,
            (first * per * 2) as u64,
            bytemuck::cast_slice(&half),
        );
        self.host.half = half;
        Ok(())
    }

    fn grow(&mut self, e: usize) -> Result<(), GpuError> {
        if e > self.upd.max_edges {
            self.last_update = None;
            self.upd = UpdateRes::new(
                &self.gpu,
                &self.w,
                self.dims,
                e,
                &self.patches,
                &self.ring_l1,
                &self.ring_l2,
                &self.ipatch,
            )?;
            self.host.reserve(e);
        }
        Ok(())
    }

    fn upload_corr_edges(&mut self, edges: &[CorrEdge], coords: &[f32]) -> Result<(), GpuError> {
        self.last_update = None;
        let e = edges.len();
        if coords.len() != e * 18 {
            return Err(GpuError::Net(NetError::EdgeShape {
                what: "coords",
                len: coords.len(),
                edges: e,
                per_edge: 18,
            }));
        }
        for ed in edges {
            if ed.patch >= self.cfg.max_patches || ed.frame >= self.cfg.ring {
                return Err(GpuError::Config(format!(
                    "edge (patch {}, frame {}) outside the store ({} patches, {} frames)",
                    ed.patch, ed.frame, self.cfg.max_patches, self.cfg.ring
                )));
            }
        }
        self.grow(e)?;
        let h = &mut self.host;
        h.edges.clear();
        for ed in edges {
            h.edges.push(ed.patch as u32);
            h.edges.push(ed.frame as u32);
        }
        self.gpu
            .upload(&self.upd.edges, 0, bytemuck::cast_slice(&h.edges));
        self.gpu
            .upload(&self.upd.coords, 0, bytemuck::cast_slice(coords));
        let (cf, fh, fw) = (self.dims.dim_fnet as u32, self.fh as u32, self.fw as u32);
        let (s1, s2) = (fh * fw * cf, (fh / 4) * (fw / 4) * cf);
        let p = p16(&[cf, fh, fw, e as u32, s1, s2]);
        self.gpu.set(&mut self.upd.corr_step, p, (e as u32, 9, 2));
        self.gpu.set(
            &mut self.upd.r0_step,
            p16(&[cf, fh, fw, e as u32, s1]),
            grid(e * 9, 64),
        );
        Ok(())
    }

    /// [`correlation`](pipeline::net::correlation) on the device: `edge.patch` indexes the patch
    /// store, `edge.frame` the ring slot; `coords` `[E][2][3][3]`; `out` `[E][882]`.
    pub fn correlation(
        &mut self,
        edges: &[CorrEdge],
        coords: &[f32],
        out: &mut [f32],
    ) -> Result<(), GpuError> {
        if out.len() != edges.len() * CORR_FEATURES {
            return Err(GpuError::Net(NetError::EdgeShape {
                what: "corr",
                len: out.len(),
                edges: edges.len(),
                per_edge: CORR_FEATURES,
            }));
        }
        if edges.is_empty() {
            return Ok(());
        }
        self.upload_corr_edges(edges, coords)?;
        let mut enc = self.gpu.encoder();
        self.gpu.record(&mut enc, [&self.upd.corr_step]);
        self.gpu.finish_read(
            enc,
            &self.upd.staging,
            &mut [(&self.upd.corr, 0, out)],
            "correlation",
        )
    }

    /// [`correlation_r0`](pipeline::net::correlation_r0) on the device (stereo block matching):
    /// `out` `[E][3][3]`.
    pub fn correlation_r0(
        &mut self,
        edges: &[CorrEdge],
        coords: &[f32],
        out: &mut [f32],
    ) -> Result<(), GpuError> {
        if out.len() != edges.len() * 9 {
            return Err(GpuError::Net(NetError::EdgeShape {
                what: "corr_r0",
                len: out.len(),
                edges: edges.len(),
                per_edge: 9,
            }));
        }
        if edges.is_empty() {
            return Ok(());
        }
        self.upload_corr_edges(edges, coords)?;
        let mut enc = self.gpu.encoder();
        self.gpu.record(&mut enc, [&self.upd.r0_step]);
        self.gpu.finish_read(
            enc,
            &self.upd.staging,
            &mut [(&self.upd.r0, 0, out)],
            "correlation r0",
        )
    }

    /// [`GpuEngine::correlation_r0`] reading back only each edge's centre pixel (`out` `[E]`,
    /// the value at index 4 of its 3×3 row): the stereo block-matching scores, a ninth of the
    /// bytes.
    pub fn correlation_r0_centres(
        &mut self,
        edges: &[CorrEdge],
        coords: &[f32],
        out: &mut [f32],
    ) -> Result<(), GpuError> {
        if out.len() != edges.len() {
            return Err(GpuError::Net(NetError::EdgeShape {
                what: "corr_r0 centres",
                len: out.len(),
                edges: edges.len(),
                per_edge: 1,
            }));
        }
        if edges.is_empty() {
            return Ok(());
        }
        self.upload_corr_edges(edges, coords)?;
        let e = edges.len();
        self.gpu.set(
            &mut self.upd.r0_centre_step,
            p16(&[e as u32, 1]),
            grid(e, 256),
        );
        let mut enc = self.gpu.encoder();
        self.gpu
            .record(&mut enc, [&self.upd.r0_step, &self.upd.r0_centre_step]);
        self.gpu.finish_read(
            enc,
            &self.upd.staging,
            &mut [(&self.upd.r0_centre, 0, out)],
            "correlation r0 centres",
        )
    }

    /// Uploads what defines the searches (16 bytes per search, and the offsets when they
    /// changed) and sets the scoring kernel's sizes; the candidates' coordinates are made on the
    /// device.
    fn bm_prepare(&mut self, searches: &[BmSearch], offsets: &[f32]) -> Result<(), GpuError> {
        let (p, n) = (searches.len(), offsets.len());
        for q in searches {
            if q.patch >= self.cfg.max_patches || q.frame >= self.cfg.ring {
                return Err(GpuError::Config(format!(
                    "block-matching search (patch {}, frame {}) outside the store ({} patches, \
                     {} frames)",
                    q.patch, q.frame, self.cfg.max_patches, self.cfg.ring
                )));
            }
        }
        let fits = self
            .bm
            .as_ref()
            .is_some_and(|b| b.patches >= p && b.cands >= n);
        if !fits {
            let (cp, cn) = self.bm.as_ref().map_or((0, 0), |b| (b.patches, b.cands));
            let cp = cp.max(p).max(self.cfg.max_new_patches);
            self.bm = Some(BmRes::new(
                &self.gpu,
                cp,
                cn.max(n),
                &self.patches,
                &self.ring_l1,
            )?);
        }
        let h = &mut self.host;
        h.bm_words.clear();
        for q in searches {
            h.bm_words.extend_from_slice(&[
                q.patch as u32,
                q.frame as u32,
                q.centre[0].to_bits(),
                q.centre[1].to_bits(),
            ]);
        }
        let b = self.bm.as_mut().ok_or_else(|| {
            GpuError::Config("block-matching buffers missing after allocation".into())
        })?;
        self.gpu
            .upload(&b.bm, 0, bytemuck::cast_slice(&self.host.bm_words));
        if b.sent_offsets != offsets {
            self.gpu
                .upload(&b.offsets, 0, bytemuck::cast_slice(offsets));
            b.sent_offsets.clear();
            b.sent_offsets.extend_from_slice(offsets);
        }
        let (cf, fh, fw) = (self.dims.dim_fnet as u32, self.fh as u32, self.fw as u32);
        self.gpu.set(
            &mut b.scores_step,
            p16(&[cf, fh, fw, p as u32, fh * fw * cf, n as u32]),
            grid(p * n, 64),
        );
        Ok(())
    }

    /// Block-matching scores with the candidates generated on the device: `out[q][s]` (`[P][n]`)
    /// is the radius-0 level-1 correlation of search `q`'s patch centre at
    /// `(centre[0] − offsets[s], centre[1])` in its ring slot, the value
    /// [`GpuEngine::correlation_r0_centres`] gives for the same coordinates. Uploads 16 bytes per
    /// search (and the offsets when they change) instead of 18 coordinates and an edge per
    /// candidate.
    pub fn block_match_scores(
        &mut self,
        searches: &[BmSearch],
        offsets: &[f32],
        out: &mut [f32],
    ) -> Result<(), GpuError> {
        let e = searches.len() * offsets.len();
        if out.len() != e {
            return Err(GpuError::Net(NetError::EdgeShape {
                what: "block-matching scores",
                len: out.len(),
                edges: searches.len(),
                per_edge: offsets.len(),
            }));
        }
        if e == 0 {
            return Ok(());
        }
        self.bm_prepare(searches, offsets)?;
        let b = self.bm.as_ref().ok_or_else(|| {
            GpuError::Config("block-matching buffers missing after allocation".into())
        })?;
        let mut enc = self.gpu.encoder();
        self.gpu.record(&mut enc, [&b.scores_step]);
        self.gpu.finish_read(
            enc,
            &b.staging,
            &mut [(&b.scores, 0, out)],
            "block-matching scores",
        )
    }

    /// [`GpuEngine::block_match_scores`] reduced on the device: per search the winner and the
    /// scores `step` candidates either side ([`StereoBest::of`] of its row, bit for bit), so
    /// 16 bytes per search come back instead of one score per candidate.
    pub fn block_match_best(
        &mut self,
        searches: &[BmSearch],
        offsets: &[f32],
        step: usize,
        out: &mut [StereoBest],
    ) -> Result<(), GpuError> {
        let p = searches.len();
        if out.len() != p {
            return Err(GpuError::Net(NetError::EdgeShape {
                what: "block-matching results",
                len: out.len(),
                edges: p,
                per_edge: 1,
            }));
        }
        if p == 0 {
            return Ok(());
        }
        if offsets.is_empty() {
            out.fill(StereoBest::NONE);
            return Ok(());
        }
        self.bm_prepare(searches, offsets)?;
        let n = offsets.len();
        // A step of n or more has no neighbours either side (and cannot overflow on the device).
        let step = step.min(n) as u32;
        let mut res = std::mem::take(&mut self.host.bm_out);
        res.resize(4 * p, 0);
        let r = match self.bm.as_mut() {
            Some(b) => {
                self.gpu.set(
                    &mut b.best_step,
                    p16(&[p as u32, n as u32, step]),
                    grid(p, 64),
                );
                let mut enc = self.gpu.encoder();
                self.gpu.record(&mut enc, [&b.scores_step, &b.best_step]);
                self.gpu.finish_read(
                    enc,
                    &b.staging,
                    &mut [(&b.best, 0, &mut res[..4 * p])],
                    "block-matching winners",
                )
            }
            None => Err(GpuError::Config(
                "block-matching buffers missing after allocation".into(),
            )),
        };
        if r.is_ok() {
            for (o, w) in out.iter_mut().zip(res.chunks_exact(4)) {
                *o = if w[0] == u32::MAX {
                    StereoBest::NONE
                } else {
                    StereoBest {
                        best: Some(w[0]),
                        scores: [
                            f32::from_bits(w[1]),
                            f32::from_bits(w[2]),
                            f32::from_bits(w[3]),
                        ],
                    }
                };
            }
        }
        self.host.bm_out = res;
        r
    }

    #[allow(clippy::too_many_arguments)]
    fn prepare_update(
        &mut self,
        net: Option<&[f32]>,
        inp: Option<&[f32]>,
        edges: Edges<'_>,
        delta: &[f32],
        weight: &[f32],
        corr: Option<&[f32]>,
    ) -> Result<usize, GpuError> {
        let e = edges.len();
        let d = self.dims.dim_inet;
        let check = |what: &'static str, len: usize, per: usize| {
            if len != e * per {
                Err(GpuError::Net(NetError::EdgeShape {
                    what,
                    len,
                    edges: e,
                    per_edge: per,
                }))
            } else {
                Ok(())
            }
        };
        if let Some(net) = net {
            check("net", net.len(), d)?;
        }
        if let Some(inp) = inp {
            check("inp", inp.len(), d)?;
        }
        if let Some(c) = corr {
            check("corr", c.len(), CORR_FEATURES)?;
        }
        check("ii", edges.ii.len(), 1)?;
        check("jj", edges.jj.len(), 1)?;
        check("delta", delta.len(), 2)?;
        check("weight", weight.len(), 2)?;
        if e == 0 {
            return Ok(0);
        }
        self.last_update = None;
        self.grow(e)?;
        let q = &self.gpu;
        if let Some(net) = net {
            q.upload(&self.upd.net, 0, bytemuck::cast_slice(net));
        }
        if let Some(inp) = inp {
            q.upload(&self.upd.inp, 0, bytemuck::cast_slice(inp));
        }
        if let Some(c) = corr {
            q.upload(&self.upd.corr, 0, bytemuck::cast_slice(c));
        }
        let h = &mut self.host;
        neighbors(
            edges.kk,
            edges.jj,
            &mut h.ix[..e],
            &mut h.jx[..e],
            &mut h.order[..e],
        );
        q.upload(&self.upd.idx[0], 0, bytemuck::cast_slice(&h.ix[..e]));
        q.upload(&self.upd.idx[1], 0, bytemuck::cast_slice(&h.jx[..e]));
        let mut ngs = [0usize; 2];
        for (a, by_pair) in [(0usize, false), (1, true)] {
            let key = |i: usize| {
                if by_pair {
                    (edges.ii[i], edges.jj[i])
                } else {
                    (edges.kk[i], 0)
                }
            };
            let order = &mut h.order_g[a][..e];
            for (i, o) in order.iter_mut().enumerate() {
                *o = i as u32;
            }
            order.sort_unstable_by_key(|&i| (key(i as usize), i));
            let start = &mut h.start[a];
            start.clear();
            start.push(0);
            for t in 0..e {
                if t > 0 && key(order[t] as usize) != key(order[t - 1] as usize) {
                    start.push(t as u32);
                }
                h.group_of[a][order[t] as usize] = start.len() as u32 - 1;
            }
            start.push(e as u32);
            ngs[a] = start.len() - 1;
            q.upload(&self.upd.order[a], 0, bytemuck::cast_slice(order));
            q.upload(&self.upd.start[a], 0, bytemuck::cast_slice(start));
            q.upload(
                &self.upd.group_of[a],
                0,
                bytemuck::cast_slice(&h.group_of[a][..e]),
            );
        }
        let rows = |r: Rows| match r {
            Rows::Edges => e,
            Rows::Groups(a) => ngs[a],
        };
        // Rewrite every step's sizes for this call.
        for (s, kind) in self.upd.steps.iter_mut().zip(&self.upd.kinds) {
            let (p, wg) = kind.params(rows(kind.rows), d);
            self.gpu.set(s, p, wg);
        }
        Ok(e)
    }

    /// Records and runs the update steps (after the correlation and the context gather, when
    /// asked) for `e` edges, reads the heads back into `delta` / `weight`, and the hidden state
    /// into `net` where it lives on the host; device states are copied into the operator's
    /// buffer before the steps and back after them, never leaving the device.
    #[allow(clippy::too_many_arguments)]
    fn finish_update(
        &mut self,
        e: usize,
        net: NetRows<'_>,
        delta: &mut [f32],
        weight: &mut [f32],
        with_corr: bool,
        gather_inp: bool,
    ) -> Result<(), GpuError> {
        let mut enc = self.gpu.encoder();
        let bytes = (e * self.dims.dim_inet * 4) as u64;
        let bank = match net {
            NetRows::Device { states, first } => {
                let b = &self.banks[states.0];
                let off = (first * self.dims.dim_inet * 4) as u64;
                enc.copy_buffer_to_buffer(&b.bufs[b.cur], off, &self.upd.net, 0, bytes);
                Some((&b.bufs[b.cur], off))
            }
            NetRows::Host(_) => None,
        };
        let first = with_corr.then_some(&self.upd.corr_step);
        let inp = gather_inp.then_some(&self.upd.inp_step);
        self.gpu.record(
            &mut enc,
            first.into_iter().chain(inp).chain(&self.upd.steps),
        );
        if let Some((buf, off)) = bank {
            enc.copy_buffer_to_buffer(&self.upd.net, 0, buf, off, bytes);
        }
        let heads = &mut self.host.heads[..4 * e];
        match net {
            NetRows::Host(net) => self.gpu.finish_read(
                enc,
                &self.upd.staging,
                &mut [
                    (&self.upd.net, 0, net),
                    (&self.upd.heads, 0, &mut heads[..]),
                ],
                "update operator",
            )?,
            NetRows::Device { .. } => self.gpu.finish_read(
                enc,
                &self.upd.staging,
                &mut [(&self.upd.heads, 0, &mut heads[..])],
                "update operator",
            )?,
        }
        for (i, hrow) in heads.chunks_exact(4).enumerate() {
            delta[2 * i] = hrow[0];
            delta[2 * i + 1] = hrow[1];
            weight[2 * i] = hrow[2];
            weight[2 * i + 1] = hrow[3];
        }
        Ok(())
    }

    /// [`UpdateWeights::forward`](pipeline::net::UpdateWeights::forward) on the device: one update
    /// step in place on `net` (`[E][dim]`) with context `inp` and correlation `corr`
    /// (`[E][882]`), writing `delta` and `weight` (`[E][2]`). An empty edge set is a no-op.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        net: &mut [f32],
        inp: &[f32],
        corr: &[f32],
        edges: Edges<'_>,
        delta: &mut [f32],
        weight: &mut [f32],
    ) -> Result<(), GpuError> {
        let e = self.prepare_update(Some(net), Some(inp), edges, delta, weight, Some(corr))?;
        if e == 0 {
            return Ok(());
        }
        self.finish_update(e, NetRows::Host(net), delta, weight, false, false)
    }

    /// Correlation and update in one submission: the correlation of `corr_edges` at `coords`
    /// (against the device's patch store and pyramids) feeds the update directly, never leaving
    /// the device. `corr_edges[e]` must describe the same edge as `edges` at `e`.
    #[allow(clippy::too_many_arguments)]
    pub fn correlate_and_update(
        &mut self,
        net: &mut [f32],
        inp: &[f32],
        corr_edges: &[CorrEdge],
        coords: &[f32],
        edges: Edges<'_>,
        delta: &mut [f32],
        weight: &mut [f32],
    ) -> Result<(), GpuError> {
        self.correlate_and_update_with(
            NetRows::Host(net),
            Some(inp),
            corr_edges,
            coords,
            edges,
            delta,
            weight,
        )
    }

    /// [`GpuEngine::correlate_and_update`] with the context rows taken from the device's context
    /// store ([`GpuEngine::patchify_resident`]): row `corr_edges[e].patch` is edge `e`'s `inp`,
    /// so only the hidden state, the edge arrays and the coordinates go up.
    #[allow(clippy::too_many_arguments)]
    pub fn correlate_and_update_resident(
        &mut self,
        net: &mut [f32],
        corr_edges: &[CorrEdge],
        coords: &[f32],
        edges: Edges<'_>,
        delta: &mut [f32],
        weight: &mut [f32],
    ) -> Result<(), GpuError> {
        self.correlate_and_update_with(
            NetRows::Host(net),
            None,
            corr_edges,
            coords,
            edges,
            delta,
            weight,
        )
    }

    /// Correlation and update with the hidden state where `net` says (host rows, or rows of a
    /// device state bank, [`GpuEngine::new_states`]) and the context rows from `inp` or, when
    /// `None`, gathered from the device's context store (row `corr_edges[e].patch`). With device
    /// states only the edge arrays and coordinates go up and only the heads come down.
    #[allow(clippy::too_many_arguments)]
    pub fn correlate_and_update_with(
        &mut self,
        net: NetRows<'_>,
        inp: Option<&[f32]>,
        corr_edges: &[CorrEdge],
        coords: &[f32],
        edges: Edges<'_>,
        delta: &mut [f32],
        weight: &mut [f32],
    ) -> Result<(), GpuError> {
        check_corr_edges(corr_edges, &edges)?;
        let host_net = match &net {
            NetRows::Host(n) => Some(&n[..]),
            NetRows::Device { states, first } => {
                let rows = self.state_rows(*states)?;
                if first + edges.len() > rows {
                    return Err(GpuError::Config(format!(
                        "update on state rows {first}..{} of a bank of {rows} rows",
                        first + edges.len()
                    )));
                }
                None
            }
        };
        let e = self.prepare_update(host_net, inp, edges, delta, weight, None)?;
        if e == 0 {
            return Ok(());
        }
        // upload_corr_edges checks every patch index against the store.
        self.upload_corr_edges(corr_edges, coords)?;
        if inp.is_none() {
            let h = &mut self.host;
            h.inp_idx.clear();
            h.inp_idx.extend(corr_edges.iter().map(|c| c.patch as i32));
            self.gpu
                .upload(&self.upd.inp_idx, 0, bytemuck::cast_slice(&h.inp_idx));
            let d = self.dims.dim_inet;
            self.gpu.set(
                &mut self.upd.inp_step,
                p16(&[e as u32, d as u32]),
                grid(e * d, 256),
            );
        }
        self.finish_update(e, net, delta, weight, true, inp.is_none())?;
        self.last_update = Some((e, inp.is_none()));
        Ok(())
    }

    /// The last [`GpuEngine::correlate_and_update_with`] call again, on the hidden state `net`
    /// (the same number of rows), with nothing but that state uploaded (and only when it lives
    /// on the host): its edge arrays, coordinates, context rows and step sizes are still on the
    /// device, and the correlation is recomputed there. The stereo refinement's second pass at
    /// the same coordinates. An error when no such call is in the buffers (another correlation
    /// or update call, or a growth of the edge buffers, came after it).
    pub fn repeat_update(
        &mut self,
        net: NetRows<'_>,
        delta: &mut [f32],
        weight: &mut [f32],
    ) -> Result<(), GpuError> {
        let Some((e, gather)) = self.last_update else {
            return Err(GpuError::Config(
                "repeat_update: no correlate-and-update call to repeat".into(),
            ));
        };
        let d = self.dims.dim_inet;
        for (what, len, per) in [("delta", delta.len(), 2), ("weight", weight.len(), 2)] {
            if len != e * per {
                return Err(GpuError::Net(NetError::EdgeShape {
                    what,
                    len,
                    edges: e,
                    per_edge: per,
                }));
            }
        }
        match &net {
            NetRows::Host(n) => {
                if n.len() != e * d {
                    return Err(GpuError::Net(NetError::EdgeShape {
                        what: "net",
                        len: n.len(),
                        edges: e,
                        per_edge: d,
                    }));
                }
                self.gpu.upload(&self.upd.net, 0, bytemuck::cast_slice(n));
            }
            NetRows::Device { states, first } => {
                let rows = self.state_rows(*states)?;
                if first + e > rows {
                    return Err(GpuError::Config(format!(
                        "update on state rows {first}..{} of a bank of {rows} rows",
                        first + e
                    )));
                }
            }
        }
        self.finish_update(e, net, delta, weight, true, gather)
    }

    /// A new, empty bank of recurrent states on the device (`[rows][dim_inet]`), with room for
    /// `capacity` rows (it grows past them). Banks live as long as the engine.
    pub fn new_states(&mut self, capacity: usize) -> Result<StatesId, GpuError> {
        let bank = StateBank::new(&self.gpu, capacity.max(1), self.dims.dim_inet)?;
        self.banks.push(bank);
        Ok(StatesId(self.banks.len() - 1))
    }

    /// Rows of a state bank.
    pub fn state_rows(&self, states: StatesId) -> Result<usize, GpuError> {
        self.banks
            .get(states.0)
            .map(|b| b.rows)
            .ok_or_else(|| GpuError::Config(format!("no state bank {}", states.0)))
    }

    /// Rebuilds a state bank from a new-from-old row map, on the device
    /// ([`FrontEnd::remap_states`](pipeline::track::FrontEnd::remap_states) semantics: row `w`
    /// becomes old row `map[w]`, or zeros for [`FRESH_STATE`]). Keeping a prefix and appending
    /// fresh rows (or truncating) is a buffer clear and uploads nothing; any other map uploads
    /// 4 bytes per row and runs one gather kernel into the bank's second buffer. Nothing is
    /// waited for: later submissions see the result.
    pub fn remap_states(&mut self, states: StatesId, map: &[u32]) -> Result<(), GpuError> {
        let rows = self.state_rows(states)?;
        let d = self.dims.dim_inet;
        if let Some((w, &r)) = map
            .iter()
            .enumerate()
            .find(|&(_, &r)| r != FRESH_STATE && r as usize >= rows)
        {
            return Err(GpuError::Config(format!(
                "state map: new row {w} names old row {r}, the bank has {rows} rows"
            )));
        }
        let n = map.len();
        let keep = map
            .iter()
            .enumerate()
            .take_while(|&(w, &r)| r as usize == w)
            .count();
        self.banks[states.0].reserve(&self.gpu, n, d)?;
        let b = &mut self.banks[states.0];
        let mut enc = self.gpu.encoder();
        if map[keep..].iter().all(|&r| r == FRESH_STATE) {
            if n > keep {
                enc.clear_buffer(
                    &b.bufs[b.cur],
                    (keep * d * 4) as u64,
                    Some(((n - keep) * d * 4) as u64),
                );
            }
        } else {
            let h = &mut self.host.state_map;
            h.clear();
            h.extend(map.iter().map(|&r| r as i32)); // FRESH_STATE (u32::MAX) → −1
            self.gpu.upload(&b.map, 0, bytemuck::cast_slice(h));
            let step = &mut b.steps[b.cur];
            self.gpu
                .set(step, p16(&[n as u32, d as u32]), grid(n * d, 256));
            self.gpu.record(&mut enc, [&*step]);
            b.cur ^= 1;
        }
        b.rows = n;
        self.gpu.queue.submit([enc.finish()]);
        self.gpu.check("remapping recurrent states")
    }

    /// Reads rows `first..first + out.len() / dim_inet` of a state bank back (tests and
    /// diagnostics; allocates a read-back buffer per call).
    pub fn read_states(
        &mut self,
        states: StatesId,
        first: usize,
        out: &mut [f32],
    ) -> Result<(), GpuError> {
        let rows = self.state_rows(states)?;
        let d = self.dims.dim_inet;
        if !out.len().is_multiple_of(d) || first + out.len() / d > rows {
            return Err(GpuError::Config(format!(
                "reading {} values from state row {first} of a bank of {rows} rows of {d}",
                out.len()
            )));
        }
        let b = &self.banks[states.0];
        let staging = self.gpu.staging(out.len());
        let enc = self.gpu.encoder();
        self.gpu.finish_read(
            enc,
            &staging,
            &mut [(&b.bufs[b.cur], first * d, out)],
            "reading recurrent states",
        )
    }

    /// Bytes uploaded to and read back from the device since it was opened (take differences
    /// around a call or a frame).
    pub fn traffic(&self) -> Traffic {
        self.gpu.traffic()
    }
}

impl HostScratch {
    fn reserve(&mut self, e: usize) {
        self.ix.resize(e, -1);
        self.jx.resize(e, -1);
        self.order.resize(e, 0);
        for a in 0..2 {
            self.order_g[a].resize(e, 0);
            self.group_of[a].resize(e, 0);
            self.start[a].reserve(e + 1);
        }
        self.edges.reserve(2 * e);
        self.inp_idx.reserve(e);
        self.heads.resize(4 * e, 0.0);
    }
}

/// Where an update call's hidden state lives.
pub enum NetRows<'a> {
    /// On the host (`[E][dim_inet]`): it goes up before the call and comes back after it.
    Host(&'a mut [f32]),
    /// Rows `first..first + E` of a device state bank: they stay on the device.
    Device {
        /// The bank.
        states: StatesId,
        /// Its first row the call uses.
        first: usize,
    },
}

/// A device state bank of a [`GpuEngine`] ([`GpuEngine::new_states`]).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct StatesId(usize);

/// One bank of recurrent states: `rows` rows of `dim` in `bufs[cur]`; a remap gathers into the
/// other buffer (`steps[cur]` reads `bufs[cur]`) and flips `cur`.
struct StateBank {
    bufs: [wgpu::Buffer; 2],
    map: wgpu::Buffer,
    steps: [Step; 2],
    cur: usize,
    rows: usize,
    cap: usize,
}

impl StateBank {
    fn new(gpu: &Gpu, cap: usize, d: usize) -> Result<StateBank, GpuError> {
        let bufs = [
            gpu.buf("states a", cap * d, None)?,
            gpu.buf("states b", cap * d, None)?,
        ];
        let map = gpu.buf("state map", cap, None)?;
        let z = [0u32; 16];
        let steps = [
            gpu.step(K::Gather, z, &[&bufs[0], &map, &bufs[1]], (0, 0, 0)),
            gpu.step(K::Gather, z, &[&bufs[1], &map, &bufs[0]], (0, 0, 0)),
        ];
        Ok(StateBank {
            bufs,
            map,
            steps,
            cur: 0,
            rows: 0,
            cap,
        })
    }

    /// Room for `n` rows: past the capacity, new buffers (twice the size, or `n`) with the
    /// current rows copied over on the device.
    fn reserve(&mut self, gpu: &Gpu, n: usize, d: usize) -> Result<(), GpuError> {
        if n <= self.cap {
            return Ok(());
        }
        let mut grown = StateBank::new(gpu, n.max(2 * self.cap), d)?;
        let mut enc = gpu.encoder();
        if self.rows > 0 {
            enc.copy_buffer_to_buffer(
                &self.bufs[self.cur],
                0,
                &grown.bufs[0],
                0,
                (self.rows * d * 4) as u64,
            );
        }
        gpu.queue.submit([enc.finish()]);
        grown.rows = self.rows;
        *self = grown;
        gpu.check("growing a state bank")
    }
}

/// One step of the update operator, as data: its kernel, which rows it runs over and its sizes.
struct Kind {
    k: K,
    rows: Rows,
    d_in: usize,
    d_out: usize,
    mode: u32,
}

impl Kind {
    fn params(&self, rows: usize, d: usize) -> ([u32; 16], (u32, u32, u32)) {
        let r = rows as u32;
        match self.k {
            K::Linear => (
                p16(&[r, self.d_in as u32, self.d_out as u32, self.mode]),
                (self.d_out.div_ceil(64) as u32, rows.div_ceil(64) as u32, 1),
            ),
            K::LayerNorm => {
                let (x, y, _) = grid(rows, 1);
                (p16(&[r, d as u32, self.mode]), (x, y, 1))
            }
            K::Add => (p16(&[(rows * d) as u32]), grid(rows * d, 256)),
            K::SoftAgg => (p16(&[r, d as u32]), grid(rows * d, 64)),
            K::Heads => (p16(&[r, d as u32]), grid(rows * 4, 64)),
            _ => (p16(&[r, d as u32]), grid(rows * d, 256)),
        }
    }
}

impl UpdateRes {
    /// The update operator's steps in order (must match [`UpdateRes::new`]).
    fn kinds(w: &NetW, d: usize) -> Vec<Kind> {
        let u = &w.update;
        let lin = |l: &LinW, mode: u32, rows: Rows| Kind {
            k: K::Linear,
            rows,
            d_in: l.d_in,
            d_out: l.d_out,
            mode,
        };
        let el = |k: K, rows: Rows| Kind {
            k,
            rows,
            d_in: d,
            d_out: d,
            mode: 0,
        };
        let ln = |relu: u32| Kind {
            k: K::LayerNorm,
            rows: Rows::Edges,
            d_in: d,
            d_out: d,
            mode: relu,
        };
        let mut v = vec![
            lin(&u.corr0, 1, Rows::Edges),
            lin(&u.corr2, 0, Rows::Edges),
            ln(1),
            el(K::Add, Rows::Edges),
            lin(&u.corr5, 2, Rows::Edges),
            ln(0),
        ];
        for c in [&u.c1, &u.c2] {
            v.push(el(K::Gather, Rows::Edges));
            v.push(lin(&c[0], 1, Rows::Edges));
            v.push(lin(&c[1], 2, Rows::Edges));
        }
        for (a, (gf, hh)) in u.agg.iter().enumerate() {
            v.push(lin(gf, 0, Rows::Edges));
            v.push(el(K::SoftAgg, Rows::Groups(a)));
            v.push(lin(hh, 0, Rows::Groups(a)));
            v.push(el(K::Scatter, Rows::Edges));
        }
        for (gr, _) in u.gru.iter().zip(&u.gru_ln) {
            v.push(ln(0));
            v.push(lin(&gr.0, 0, Rows::Edges));
            v.push(el(K::GatePrep, Rows::Edges));
            v.push(lin(&gr.1, 0, Rows::Edges));
            v.push(el(K::GateCombine, Rows::Edges));
        }
        v.push(el(K::Heads, Rows::Edges));
        v
    }

    #[allow(clippy::too_many_arguments)]
    fn new(
        gpu: &Gpu,
        w: &NetW,
        dims: NetDims,
        e: usize,
        patches: &wgpu::Buffer,
        l1: &wgpu::Buffer,
        l2: &wgpu::Buffer,
        context: &wgpu::Buffer,
    ) -> Result<UpdateRes, GpuError> {
        let d = dims.dim_inet;
        let f = |n: usize, l: &str| gpu.buf(l, n, None);
        let net = f(e * d, "net")?;
        let inp = f(e * d, "inp")?;
        let corr = f(e * CORR_FEATURES, "corr")?;
        let t1 = f(2 * e * d, "t1")?;
        let t2 = f(2 * e * d, "t2")?;
        let t3 = f(e * d, "t3")?;
        let groups = f(e * d, "groups")?;
        let groups_h = f(e * d, "groups_h")?;
        let heads = f(4 * e, "heads")?;
        let idx = [f(e, "ix")?, f(e, "jx")?];
        let order = [f(e, "order kk")?, f(e, "order ij")?];
        let start = [f(e + 1, "start kk")?, f(e + 1, "start ij")?];
        let group_of = [f(e, "group kk")?, f(e, "group ij")?];
        let edges = f(2 * e, "edges")?;
        let coords = f(18 * e, "coords")?;
        let r0 = f(9 * e, "r0")?;
        let r0_centre = f(e, "r0 centres")?;
        let centre_idx: Vec<i32> = (0..e as i32).map(|i| 9 * i + 4).collect();
        let r0_centre_idx =
            gpu.buf("r0 centre rows", e, Some(bytemuck::cast_slice(&centre_idx)))?;
        let inp_idx = f(e, "context rows")?;
        let u = &w.update;
        let z = [0u32; 16];
        let s = |k: K, bufs: &[&wgpu::Buffer]| gpu.step(k, z, bufs, (0, 0, 0));
        let lin = |l: &LinW, x: &wgpu::Buffer, y: &wgpu::Buffer| s(K::Linear, &[x, &l.w, &l.b, y]);
        let ln = |l: &LnW, x: &wgpu::Buffer| s(K::LayerNorm, &[&l.w, &l.b, x]);
        let mut steps = vec![
            lin(&u.corr0, &corr, &t1),
            lin(&u.corr2, &t1, &t2),
            ln(&u.corr_ln, &t2),
            s(K::Add, &[&inp, &net]),
            lin(&u.corr5, &t2, &net),
            ln(&u.norm, &net),
        ];
        for (c, ix) in [(&u.c1, &idx[0]), (&u.c2, &idx[1])] {
            steps.push(s(K::Gather, &[&net, ix, &t1]));
            steps.push(lin(&c[0], &t1, &t2));
            steps.push(lin(&c[1], &t2, &net));
        }
        for (a, (gf, hh)) in u.agg.iter().enumerate() {
            steps.push(lin(gf, &net, &t1));
            steps.push(s(K::SoftAgg, &[&t1, &order[a], &start[a], &groups]));
            steps.push(lin(hh, &groups, &groups_h));
            steps.push(s(K::Scatter, &[&groups_h, &group_of[a], &net]));
        }
        for (gr, lnw) in u.gru.iter().zip(&u.gru_ln) {
            steps.push(ln(lnw, &net));
            steps.push(lin(&gr.0, &net, &t1));
            steps.push(s(K::GatePrep, &[&t1, &t2]));
            steps.push(lin(&gr.1, &t2, &t3));
            steps.push(s(K::GateCombine, &[&t1, &t3, &net]));
        }
        steps.push(s(K::Heads, &[&net, &u.heads.0, &u.heads.1, &heads]));
        let kinds = Self::kinds(w, d);
        debug_assert_eq!(steps.len(), kinds.len());
        let corr_step = s(K::Corr, &[patches, l1, l2, &edges, &coords, &corr]);
        let r0_step = s(K::CorrR0, &[patches, l1, &edges, &coords, &r0]);
        let r0_centre_step = s(K::Gather, &[&r0, &r0_centre_idx, &r0_centre]);
        let inp_step = s(K::Gather, &[context, &inp_idx, &inp]);
        let staging = gpu.staging(e * (d + 4).max(CORR_FEATURES));
        Ok(UpdateRes {
            max_edges: e,
            net,
            inp,
            corr,
            _keep: [t1, t2, t3, groups, groups_h],
            heads,
            idx,
            order,
            start,
            group_of,
            edges,
            coords,
            r0,
            r0_centre,
            _r0_centre_idx: r0_centre_idx,
            r0_centre_step,
            steps,
            kinds,
            corr_step,
            r0_step,
            inp_idx,
            inp_step,
            staging,
        })
    }
}

/// `corr_edges` must describe the update's edges one for one.
fn check_corr_edges(corr_edges: &[CorrEdge], edges: &Edges<'_>) -> Result<(), GpuError> {
    if corr_edges.len() != edges.len() {
        return Err(GpuError::Net(NetError::EdgeShape {
            what: "corr_edges",
            len: corr_edges.len(),
            edges: edges.len(),
            per_edge: 1,
        }));
    }
    Ok(())
}
