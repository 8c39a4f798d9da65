//! What the tracker asks of the network, per frame: [`FrontEnd`], and its implementation on the
//! CPU network ([`DevoFrontEnd`] over [`DevoNet`]).
//!
//! The tracker owns the patch graph, poses, depths and BA; a front end owns the per-frame
//! features, kept in **feature slots** `0..slots` that the tracker assigns (a free list, not the
//! reference's `n mod 32` ring: a slot keeps its features until the tracker encodes another frame
//! into it), and the update operator's **recurrent states**, one row of `hidden_dim` values per
//! edge in each [`StateSet`]. The tracker says how the rows follow its edge list
//! ([`FrontEnd::remap_states`]: a new-from-old row map after it adds, drops or reorders edges),
//! so a GPU front end can keep them on the device. Coordinates are ¼-resolution pixels (the
//! feature grid), integer `k` = centre of feature pixel `k`.
//!
//! Call order per frame: [`FrontEnd::encode_left`] (always), [`FrontEnd::encode_right`] (only if
//! the frame is kept), or both at once in [`FrontEnd::encode_stereo`] (when the frame will be
//! kept, or speculatively where [`FrontEnd::parallel_stereo`]), then any number of [`FrontEnd::update`], [`FrontEnd::stereo_scores`] (or
//! [`FrontEnd::stereo_best`]), [`FrontEnd::stereo_refine`] and [`FrontEnd::remap_states`] calls.
//! Implementations: [`DevoFrontEnd`] here, the GPU backend, and the ground-truth oracle of the
//! root package's tests.

use crate::net::{
    CORR_FEATURES, CorrEdge, CorrPyramid, DevoNet, Edges, FrameFeatures, FrameScratch, NetError,
    PatchSelector, SelectError, SplitMix64, Threads, UpdateOut, UpdateScratch, correlation_par,
    correlation_r0, patchify,
};

/// Sizes a front end reports once the image size is known.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FeatureGrid {
    /// Feature-grid height `h` (≈ H/4).
    pub h: usize,
    /// Feature-grid width `w` (≈ W/4).
    pub w: usize,
    /// Per-edge recurrent state size (384 for the official network; 0 for an oracle).
    pub hidden_dim: usize,
}

/// One temporal edge as the front end sees it: patch `patch` of the frame in feature slot
/// `source_slot`, observed in the frame of `target_slot`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EdgeRef {
    /// Feature slot of the patch's frame.
    pub source_slot: u32,
    /// Patch index within its frame (`0..M`).
    pub patch: u32,
    /// Feature slot of the target frame.
    pub target_slot: u32,
    /// Source keyframe id (increases with time; the update operator's `ii`).
    pub ii: i64,
    /// Target keyframe id (the update operator's `jj`; neighbours are ordered by it).
    pub jj: i64,
}

impl EdgeRef {
    /// Global patch id for grouping (`kk`): unique among live patches.
    pub fn kk(&self, patches_per_frame: usize) -> i64 {
        self.source_slot as i64 * patches_per_frame as i64 + self.patch as i64
    }
}

/// A patch named by its feature slot and index (stereo calls).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchRef {
    /// Feature slot of the patch's frame.
    pub slot: u32,
    /// Patch index within its frame.
    pub patch: u32,
    /// The frame's keyframe id (for the update operator's `ii = jj`).
    pub frame_id: i64,
    /// The patch centre on the left image (¼-res px).
    pub centre: [f32; 2],
}

/// One patch's block-matching result ([`FrontEnd::stereo_best`]): the winning candidate and the
/// scores at `best − step`, `best` and `best + step` (NaN where that candidate does not exist,
/// or all three NaN when no score is finite).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoBest {
    /// Index of the winning offset; `None` when no score is finite.
    pub best: Option<u32>,
    /// Scores at `best − step`, `best`, `best + step`.
    pub scores: [f32; 3],
}

impl StereoBest {
    /// No winner.
    pub const NONE: StereoBest = StereoBest {
        best: None,
        scores: [f32::NAN; 3],
    };

    /// The result for one patch's candidate scores `row`
    /// ([`best_candidate`](super::stereo::best_candidate) picks the winner).
    pub fn of(row: &[f32], step: usize) -> StereoBest {
        let Some(b) = super::stereo::best_candidate(row) else {
            return StereoBest::NONE;
        };
        let at = |i: Option<usize>| i.and_then(|i| row.get(i)).copied().unwrap_or(f32::NAN);
        StereoBest {
            best: Some(b as u32),
            scores: [at(b.checked_sub(step)), row[b], at(b.checked_add(step))],
        }
    }

    /// [`subpixel_offset`](super::stereo::subpixel_offset) of the winner (in units of `step`
    /// candidates): the same value as on the full row, since a missing neighbour is NaN here.
    pub fn subpixel(&self) -> f64 {
        if self.best.is_none() {
            return 0.0;
        }
        super::stereo::subpixel_offset(&self.scores, 1, 1)
    }
}

/// The recurrent-state arrays a front end keeps for the tracker (`[rows][hidden_dim]` each).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StateSet {
    /// Temporal edges: row `e` belongs to the tracker's edge `e` (what [`FrontEnd::update`]
    /// passes as `edges[e]`).
    Temporal,
    /// Left→right stereo edges, one row per live patch in the tracker's patch order
    /// ([`FrontEnd::stereo_refine`]).
    Stereo,
    /// The motion probe's edges during initialisation (tracker.md §7.2), reset before each
    /// probe.
    Probe,
}

impl StateSet {
    /// Every set, in a fixed order (index = position).
    pub const ALL: [StateSet; 3] = [StateSet::Temporal, StateSet::Stereo, StateSet::Probe];

    /// Position in [`StateSet::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// In a [`FrontEnd::remap_states`] map: this row starts from a zero state (a new edge).
pub const FRESH_STATE: u32 = u32::MAX;

/// Why a front-end call failed. The tracker turns these into [`super::TrackError`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FrontEndError {
    /// The network rejected an input (wrong size).
    #[error("network: {0}")]
    Net(#[from] NetError),
    /// Patch selection failed (too small a score map for `M` patches).
    #[error("patch selection: {0}")]
    Select(#[from] SelectError),
    /// Anything else, in words (other implementations).
    #[error("{0}")]
    Other(String),
}

/// The network-side operations the tracker needs. All buffers are the caller's; an
/// implementation should not allocate per call in steady state.
pub trait FrontEnd {
    /// Prepares for `width × height` voxel grids, `patches_per_frame` patches per frame and
    /// `slots` feature slots; returns the grid sizes. Called once by `Tracker::new`.
    fn prepare(
        &mut self,
        width: usize,
        height: usize,
        patches_per_frame: usize,
        slots: usize,
    ) -> Result<FeatureGrid, FrontEndError>;

    /// Encodes the left voxel grid (`[5][H][W]`, normalised as network.md §1.2) of the frame at
    /// `t_us` into `slot`: matching and context features, and the `M` selected patch centres,
    /// written to `centres` (integers in `[1, w−2] × [1, h−2]`, as floats).
    fn encode_left(
        &mut self,
        slot: u32,
        t_us: i64,
        voxels: &[f32],
        centres: &mut [[f32; 2]],
    ) -> Result<(), FrontEndError>;

    /// Encodes the right voxel grid of the frame in `slot` (matching features only).
    fn encode_right(&mut self, slot: u32, voxels: &[f32]) -> Result<(), FrontEndError>;

    /// Both grids of the frame in `slot` at once: the same features and centres as
    /// [`FrontEnd::encode_left`] then [`FrontEnd::encode_right`] (what the default does), in
    /// whatever order or concurrency the implementation likes. The tracker calls it instead of
    /// the two when the frame will be kept, and also for a motion-probe frame when
    /// [`FrontEnd::parallel_stereo`] says the right pass costs no wall time.
    fn encode_stereo(
        &mut self,
        slot: u32,
        t_us: i64,
        left: &[f32],
        right: &[f32],
        centres: &mut [[f32; 2]],
    ) -> Result<(), FrontEndError> {
        self.encode_left(slot, t_us, left, centres)?;
        self.encode_right(slot, right)
    }

    /// True when [`FrontEnd::encode_stereo`] runs the right pass beside the left one (on another
    /// core), so encoding the right grid of a frame that the motion probe may still reject costs
    /// little wall time. Default: false (the tracker then encodes a probe frame's right grid only
    /// once the frame is kept).
    fn parallel_stereo(&self) -> bool {
        false
    }

    /// Rebuilds state set `set` from a new-from-old row map: afterwards it has `map.len()` rows
    /// and row `w` holds what row `map[w]` held before, or zeros where `map[w]` is
    /// [`FRESH_STATE`]. Rows may be dropped, duplicated or reordered; a source row past the
    /// set's current rows is an error (the set is left as it was). Appending `n` new edges is
    /// `[0, 1, …, rows − 1, FRESH × n]`, dropping edges lists the kept rows in order, and an
    /// empty map empties the set. Sets start empty.
    fn remap_states(&mut self, set: StateSet, map: &[u32]) -> Result<(), FrontEndError>;

    /// One update-operator pass on edges `edges` whose recurrent states are rows
    /// `0..edges.len()` of `set` (updated in place; the set must have at least that many rows):
    /// `coords` `[E][2][3][3]` are the reprojected patch pixels in the target frame (x plane,
    /// then y plane); writes `delta` and `weight` (`[E][2]`: correction of the patch centre in
    /// ¼-res px, confidences in (0, 1)).
    fn update(
        &mut self,
        set: StateSet,
        edges: &[EdgeRef],
        coords: &[f32],
        delta: &mut [f32],
        weight: &mut [f32],
    ) -> Result<(), FrontEndError>;

    /// Block-matching scores (tracker.md §8.1): for each patch and each x offset `offsets[s]`
    /// (¼-res px), the score of the patch centre's matching feature against the **right**
    /// level-1 map of the patch's own frame at `(x − offsets[s], y)` (bilinear, zero padding).
    /// `scores` is `[P][offsets.len()]`; the tracker takes the argmax.
    fn stereo_scores(
        &mut self,
        patches: &[PatchRef],
        offsets: &[f32],
        scores: &mut [f32],
    ) -> Result<(), FrontEndError>;

    /// Block matching reduced per patch (tracker.md §8.1): for each patch the winner of
    /// [`FrontEnd::stereo_scores`] over `offsets` ([`StereoBest::of`]: first maximum, non-finite
    /// scores never win) and the scores `step` candidates either side of it, which is all the
    /// tracker reads. `out` is `[P]`. The default scores every candidate into `scratch`
    /// (`[P][offsets.len()]`, grown as needed) and reduces on the host; a device front end can
    /// reduce where the scores are and send back one [`StereoBest`] per patch.
    fn stereo_best(
        &mut self,
        patches: &[PatchRef],
        offsets: &[f32],
        step: usize,
        scratch: &mut Vec<f32>,
        out: &mut [StereoBest],
    ) -> Result<(), FrontEndError> {
        let n = offsets.len();
        if out.len() < patches.len() {
            return Err(FrontEndError::Other(format!(
                "{} block-matching results for {} patches",
                out.len(),
                patches.len()
            )));
        }
        scratch.resize(patches.len() * n, 0.0);
        self.stereo_scores(patches, offsets, scratch)?;
        for (q, b) in out[..patches.len()].iter_mut().enumerate() {
            *b = StereoBest::of(&scratch[q * n..(q + 1) * n], step);
        }
        Ok(())
    }

    /// Stereo refinement (§8.2): update-operator passes on left→right edges at the fixed
    /// coordinates `coords` (`[P][2][3][3]`, in the right image of the patch's frame); patch
    /// `q`'s recurrent state is row `first_row + q` of [`StateSet::Stereo`] (updated in place);
    /// writes the confidences to `weight` (`[P][2]`). The delta is discarded
    /// (`use_update_for_BM = False`).
    fn stereo_refine(
        &mut self,
        patches: &[PatchRef],
        first_row: usize,
        coords: &[f32],
        weight: &mut [f32],
    ) -> Result<(), FrontEndError>;
}

/// Recurrent states kept on the host, one `[rows][dim]` array per [`StateSet`], with
/// [`FrontEnd::remap_states`] semantics (for CPU front ends and tests). Remapping reuses its
/// buffers: no allocation once they have reached their largest size.
#[derive(Debug, Clone, Default)]
pub struct HostStates {
    dim: usize,
    sets: [Vec<f32>; 3],
    scratch: Vec<f32>,
}

impl HostStates {
    /// Empty sets of `dim` values per row.
    pub fn new(dim: usize) -> HostStates {
        HostStates {
            dim,
            ..HostStates::default()
        }
    }

    /// Values per row.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Rows of `set`.
    pub fn rows(&self, set: StateSet) -> usize {
        self.sets[set.index()]
            .len()
            .checked_div(self.dim)
            .unwrap_or(0)
    }

    /// The rows of `set`, `[rows][dim]`.
    pub fn get(&self, set: StateSet) -> &[f32] {
        &self.sets[set.index()]
    }

    /// Rows `first..first + n` of `set`, mutable; an error naming the set when it has fewer.
    pub fn rows_mut(
        &mut self,
        set: StateSet,
        first: usize,
        n: usize,
    ) -> Result<&mut [f32], FrontEndError> {
        let rows = self.rows(set);
        if first + n > rows && self.dim > 0 {
            return Err(FrontEndError::Other(format!(
                "{set:?} states: rows {first}..{} asked for, the set has {rows}",
                first + n
            )));
        }
        let d = self.dim;
        Ok(&mut self.sets[set.index()][first * d..(first + n) * d])
    }

    /// [`FrontEnd::remap_states`] on the host.
    pub fn remap(&mut self, set: StateSet, map: &[u32]) -> Result<(), FrontEndError> {
        check_state_map(set, map, self.rows(set), self.dim)?;
        let d = self.dim;
        let v = &mut self.sets[set.index()];
        if map
            .iter()
            .enumerate()
            .all(|(w, &r)| r == FRESH_STATE || r as usize >= w)
        {
            // In place, front to back: row `w` reads a row at or after `w`, not yet overwritten.
            if v.len() < map.len() * d {
                v.resize(map.len() * d, 0.0);
            }
            for (w, &r) in map.iter().enumerate() {
                if r == FRESH_STATE {
                    v[w * d..(w + 1) * d].fill(0.0);
                } else if r as usize != w {
                    v.copy_within(r as usize * d..(r as usize + 1) * d, w * d);
                }
            }
            v.truncate(map.len() * d);
        } else {
            self.scratch.clear();
            for &r in map {
                if r == FRESH_STATE {
                    self.scratch.resize(self.scratch.len() + d, 0.0);
                } else {
                    self.scratch
                        .extend_from_slice(&v[r as usize * d..(r as usize + 1) * d]);
                }
            }
            std::mem::swap(v, &mut self.scratch);
        }
        Ok(())
    }
}

/// Checks a [`FrontEnd::remap_states`] map against a set of `rows` rows (for implementations):
/// every entry is [`FRESH_STATE`] or a current row. With `dim = 0` (no states) any map passes.
pub fn check_state_map(
    set: StateSet,
    map: &[u32],
    rows: usize,
    dim: usize,
) -> Result<(), FrontEndError> {
    if dim == 0 {
        return Ok(());
    }
    match map
        .iter()
        .enumerate()
        .find(|&(_, &r)| r != FRESH_STATE && r as usize >= rows)
    {
        Some((w, &r)) => Err(FrontEndError::Other(format!(
            "{set:?} state map: new row {w} names old row {r}, the set has {rows} rows"
        ))),
        None => Ok(()),
    }
}

/// Per-slot features of the CPU network.
#[derive(Debug, Default)]
struct SlotFeatures {
    left: CorrPyramid,
    right: CorrPyramid,
}

/// [`FrontEnd`] on the CPU network. Patch selection is network.md §4 (`scorer`, `multi`, grid),
/// seeded; features of every slot are kept (left and right pyramids, `gmap`, `imap`).
pub struct DevoFrontEnd {
    net: DevoNet,
    threads: Threads,
    rng: SplitMix64,
    m: usize,
    voxel_size: Option<(usize, usize)>,
    grid: FeatureGrid,
    frame: FrameScratch,
    /// Single-threaded scratch of the four passes of [`FrontEnd::encode_stereo`] with
    /// [`Threads::All`] (scorer, inet, left fnet, right fnet).
    passes: [FrameScratch; 4],
    feats: FrameFeatures,
    right_fmap: Vec<f32>,
    selector: PatchSelector,
    slots: Vec<SlotFeatures>,
    /// `[slots·M][3][3][c]` channel-last matching patches (row = `slot·M + p`).
    gmap: Vec<f32>,
    /// `[slots·M][dim]` context vectors.
    imap: Vec<f32>,
    upd: UpdateScratch,
    corr: Vec<f32>,
    inp: Vec<f32>,
    ii: Vec<i64>,
    jj: Vec<i64>,
    kk: Vec<i64>,
    cedges: Vec<CorrEdge>,
    bm_coords: Vec<f32>,
    bm_out: Vec<f32>,
    delta_scratch: Vec<f32>,
    states: HostStates,
}

impl DevoFrontEnd {
    /// Wraps `net`; `threads` bounds the cores one GEMM may use, and with [`Threads::All`] the
    /// stereo encode runs its passes side by side ([`FrontEnd::parallel_stereo`]); `seed` seeds
    /// patch selection.
    pub fn new(net: DevoNet, threads: Threads, seed: u64) -> DevoFrontEnd {
        let dim = net.dims().dim_inet;
        DevoFrontEnd {
            net,
            threads,
            rng: SplitMix64(seed),
            m: 0,
            voxel_size: None,
            grid: FeatureGrid {
                h: 0,
                w: 0,
                hidden_dim: dim,
            },
            frame: FrameScratch::new(threads),
            passes: std::array::from_fn(|_| FrameScratch::new(Threads::Single)),
            feats: FrameFeatures::default(),
            right_fmap: Vec::new(),
            selector: PatchSelector::new(),
            slots: Vec::new(),
            gmap: Vec::new(),
            imap: Vec::new(),
            upd: UpdateScratch::new(0, dim, threads),
            corr: Vec::new(),
            inp: Vec::new(),
            ii: Vec::new(),
            jj: Vec::new(),
            kk: Vec::new(),
            cedges: Vec::new(),
            bm_coords: Vec::new(),
            bm_out: Vec::new(),
            delta_scratch: Vec::new(),
            states: HostStates::new(dim),
        }
    }

    /// The network.
    pub fn net(&self) -> &DevoNet {
        &self.net
    }

    /// The recurrent states this front end keeps for the tracker (tests and diagnostics).
    pub fn states(&self) -> &HostStates {
        &self.states
    }

    /// The left frame's per-slot outputs once `self.feats` holds its features and `centres` its
    /// patch centres: matching patches (`gmap`) and context vectors (`imap`) of slot `s`.
    fn store_left_patches(&mut self, s: usize, centres: &[[f32; 2]]) {
        let m = self.m;
        let dims = self.net.dims();
        let (c, d) = (dims.dim_fnet, dims.dim_inet);
        let f = &self.feats;
        patchify(
            &f.fmap,
            c,
            f.h,
            f.w,
            &centres[..m],
            1,
            true,
            &mut self.gmap[s * m * 9 * c..(s + 1) * m * 9 * c],
        );
        patchify(
            &f.imap,
            d,
            f.h,
            f.w,
            &centres[..m],
            0,
            true,
            &mut self.imap[s * m * d..(s + 1) * m * d],
        );
    }

    /// [`FrontEnd::encode_stereo`] on the cores of the pool: its four passes, each
    /// single-threaded, as two pairs of fork-join tasks — (left fnet + left pyramid, scorer +
    /// patch selection) and (right fnet + right pyramid, inet) — so that on two cores each core
    /// starts one pair with one of the two longest passes (fnet, with its instance norms, is
    /// the slowest encoder at both sizes) and an idle core steals the other's second task
    /// (balance, and progress when one core is taken by another process); then the patches are
    /// cut out. Every output is what the serial calls give, bit for bit (the same kernels on
    /// the same inputs, one thread each).
    fn encode_stereo_parallel(
        &mut self,
        s: usize,
        left: &[f32],
        right: &[f32],
        centres: &mut [[f32; 2]],
    ) -> Result<(), FrontEndError> {
        let m = self.m;
        let (vh, vw) = self.voxel_size.ok_or_else(|| {
            FrontEndError::Other("encode_stereo called before prepare".to_string())
        })?;
        let too_small = NetError::InputTooSmall { h: vh, w: vw };
        let (fh, fw) = self.net.feature_size(vh, vw).ok_or(too_small.clone())?;
        let (sh, sw) = self.net.score_size(vh, vw).ok_or(too_small)?;
        if centres.len() < m {
            return Err(FrontEndError::Other(format!(
                "encode_stereo: {} centres given for {m} patches",
                centres.len()
            )));
        }
        let slots = self.slots.len();
        let SlotFeatures {
            left: left_pyr,
            right: right_pyr,
        } = self.slots.get_mut(s).ok_or_else(|| {
            FrontEndError::Other(format!("feature slot {s} of {slots} asked for"))
        })?;
        let net = &self.net;
        let [s_score, s_inet, s_left, s_right] = &mut self.passes;
        let FrameFeatures {
            fmap, imap, scores, ..
        } = &mut self.feats;
        let (selector, rng) = (&mut self.selector, &mut self.rng);
        let right_fmap = &mut self.right_fmap;
        let mut r: [Result<(), FrontEndError>; 4] = std::array::from_fn(|_| Ok(()));
        let [r_score, r_inet, r_left, r_right] = &mut r;
        crate::join(
            true,
            || {
                crate::join(
                    true,
                    || {
                        *r_left = net.run_fnet(left, vh, vw, s_left, fmap).map_err(Into::into);
                        left_pyr.build(fmap);
                    },
                    || {
                        *r_score = (|| {
                            net.run_scorer(left, vh, vw, s_score, scores)?;
                            selector.select(scores, sh, sw, m, rng, &mut centres[..m])?;
                            Ok(())
                        })();
                    },
                )
            },
            || {
                crate::join(
                    true,
                    || {
                        *r_right = net
                            .run_fnet(right, vh, vw, s_right, right_fmap)
                            .map_err(Into::into);
                        right_pyr.build(right_fmap);
                    },
                    || *r_inet = net.run_inet(left, vh, vw, s_inet, imap).map_err(Into::into),
                )
            },
        );
        r.into_iter().try_for_each(|x| x)?;
        let f = &mut self.feats;
        (f.h, f.w, f.sh, f.sw) = (fh, fw, sh, sw);
        self.store_left_patches(s, centres);
        Ok(())
    }

    fn grow_edges(&mut self, e: usize) {
        let d = self.grid.hidden_dim;
        if self.corr.len() < e * CORR_FEATURES {
            self.corr.resize(e * CORR_FEATURES, 0.0);
            self.inp.resize(e * d, 0.0);
            self.upd = UpdateScratch::new(e, d, self.threads);
        }
    }

    /// Runs the correlation + update operator on the edges in `self.cedges` / `ii` / `jj` / `kk`
    /// against the left (`right = false`) or right pyramids, with their states in rows
    /// `first_row..` of `set`.
    fn run_update(
        &mut self,
        set: StateSet,
        first_row: usize,
        coords: &[f32],
        delta: &mut [f32],
        weight: &mut [f32],
        right: bool,
    ) -> Result<(), FrontEndError> {
        let e = self.cedges.len();
        let mut states = std::mem::take(&mut self.states);
        let r = states
            .rows_mut(set, first_row, e)
            .and_then(|hidden| self.run_update_on(hidden, coords, delta, weight, right));
        self.states = states;
        r
    }

    fn run_update_on(
        &mut self,
        hidden: &mut [f32],
        coords: &[f32],
        delta: &mut [f32],
        weight: &mut [f32],
        right: bool,
    ) -> Result<(), FrontEndError> {
        let e = self.cedges.len();
        let d = self.grid.hidden_dim;
        // One small vector of references per call (slots ≤ a few dozen).
        let pyrs: Vec<&CorrPyramid> = self
            .slots
            .iter()
            .map(|s| if right { &s.right } else { &s.left })
            .collect();
        correlation_par(
            &self.gmap,
            &pyrs,
            &self.cedges,
            coords,
            &mut self.corr[..e * CORR_FEATURES],
            self.threads,
        );
        drop(pyrs);
        for (i, edge) in self.cedges.iter().enumerate() {
            self.inp[i * d..(i + 1) * d]
                .copy_from_slice(&self.imap[edge.patch * d..(edge.patch + 1) * d]);
        }
        self.net.update().forward(
            hidden,
            &self.inp[..e * d],
            &self.corr[..e * CORR_FEATURES],
            Edges {
                ii: &self.ii[..e],
                jj: &self.jj[..e],
                kk: &self.kk[..e],
            },
            UpdateOut { delta, weight },
            &mut self.upd,
        )?;
        Ok(())
    }
}

impl FrontEnd for DevoFrontEnd {
    fn prepare(
        &mut self,
        width: usize,
        height: usize,
        patches_per_frame: usize,
        slots: usize,
    ) -> Result<FeatureGrid, FrontEndError> {
        let (h, w) = self
            .net
            .feature_size(height, width)
            .ok_or(NetError::InputTooSmall {
                h: height,
                w: width,
            })?;
        let c = self.net.dims().dim_fnet;
        let d = self.net.dims().dim_inet;
        self.m = patches_per_frame;
        self.voxel_size = Some((height, width));
        self.grid = FeatureGrid {
            h,
            w,
            hidden_dim: d,
        };
        self.slots = (0..slots)
            .map(|_| SlotFeatures {
                left: CorrPyramid::new(c, h, w),
                right: CorrPyramid::new(c, h, w),
            })
            .collect();
        self.gmap = vec![0.0; slots * patches_per_frame * 9 * c];
        self.imap = vec![0.0; slots * patches_per_frame * d];
        self.states = HostStates::new(d);
        Ok(self.grid)
    }

    fn encode_left(
        &mut self,
        slot: u32,
        _t_us: i64,
        voxels: &[f32],
        centres: &mut [[f32; 2]],
    ) -> Result<(), FrontEndError> {
        let (m, s) = (self.m, slot as usize);
        let (vh, vw) = self
            .voxel_size
            .ok_or_else(|| FrontEndError::Other("encode_left called before prepare".to_string()))?;
        self.net
            .encode(voxels, vh, vw, true, &mut self.frame, &mut self.feats)?;
        let f = &self.feats;
        self.selector
            .select(&f.scores, f.sh, f.sw, m, &mut self.rng, &mut centres[..m])?;
        self.store_left_patches(s, centres);
        self.slots[s].left.build(&self.feats.fmap);
        Ok(())
    }

    fn encode_right(&mut self, slot: u32, voxels: &[f32]) -> Result<(), FrontEndError> {
        let (vh, vw) = self.voxel_size.ok_or_else(|| {
            FrontEndError::Other("encode_right called before prepare".to_string())
        })?;
        self.net
            .run_fnet(voxels, vh, vw, &mut self.frame, &mut self.right_fmap)?;
        self.slots[slot as usize].right.build(&self.right_fmap);
        Ok(())
    }

    fn encode_stereo(
        &mut self,
        slot: u32,
        t_us: i64,
        left: &[f32],
        right: &[f32],
        centres: &mut [[f32; 2]],
    ) -> Result<(), FrontEndError> {
        if self.parallel_stereo() {
            self.encode_stereo_parallel(slot as usize, left, right, centres)
        } else {
            self.encode_left(slot, t_us, left, centres)?;
            self.encode_right(slot, right)
        }
    }

    /// With [`Threads::All`] on more than one core.
    fn parallel_stereo(&self) -> bool {
        self.threads == Threads::All
            && faer::utils::thread::parallelism_degree(faer::Par::rayon(0)) > 1
    }

    fn remap_states(&mut self, set: StateSet, map: &[u32]) -> Result<(), FrontEndError> {
        self.states.remap(set, map)
    }

    fn update(
        &mut self,
        set: StateSet,
        edges: &[EdgeRef],
        coords: &[f32],
        delta: &mut [f32],
        weight: &mut [f32],
    ) -> Result<(), FrontEndError> {
        let m = self.m;
        self.grow_edges(edges.len());
        self.cedges.clear();
        self.ii.clear();
        self.jj.clear();
        self.kk.clear();
        for e in edges {
            let kk = e.kk(m);
            self.cedges.push(CorrEdge {
                patch: kk as usize,
                frame: e.target_slot as usize,
            });
            self.ii.push(e.ii);
            self.jj.push(e.jj);
            self.kk.push(kk);
        }
        self.run_update(set, 0, coords, delta, weight, false)
    }

    fn stereo_scores(
        &mut self,
        patches: &[PatchRef],
        offsets: &[f32],
        scores: &mut [f32],
    ) -> Result<(), FrontEndError> {
        let m = self.m;
        let n = offsets.len();
        self.cedges.clear();
        self.bm_coords.clear();
        for q in patches {
            let kk = q.slot as usize * m + q.patch as usize;
            for &o in offsets {
                self.cedges.push(CorrEdge {
                    patch: kk,
                    frame: q.slot as usize,
                });
                // Only the centre pixel is scored (quirk 16: the reference evaluates all 9 and
                // keeps the centre); non-finite coordinates make the kernel skip a pixel.
                let base = self.bm_coords.len();
                self.bm_coords.resize(base + 18, f32::NAN);
                self.bm_coords[base + 4] = q.centre[0] - o;
                self.bm_coords[base + 9 + 4] = q.centre[1];
            }
        }
        let e = self.cedges.len();
        if self.bm_out.len() < 9 * e {
            self.bm_out.resize(9 * e, 0.0);
        }
        let pyrs: Vec<&CorrPyramid> = self.slots.iter().map(|s| &s.right).collect();
        correlation_r0(
            &self.gmap,
            &pyrs,
            &self.cedges,
            &self.bm_coords,
            &mut self.bm_out[..9 * e],
        );
        for (i, s) in scores[..patches.len() * n].iter_mut().enumerate() {
            *s = self.bm_out[9 * i + 4];
        }
        Ok(())
    }

    fn stereo_refine(
        &mut self,
        patches: &[PatchRef],
        first_row: usize,
        coords: &[f32],
        weight: &mut [f32],
    ) -> Result<(), FrontEndError> {
        let m = self.m;
        let p = patches.len();
        self.grow_edges(p);
        self.cedges.clear();
        self.ii.clear();
        self.jj.clear();
        self.kk.clear();
        for q in patches {
            let kk = q.slot as i64 * m as i64 + q.patch as i64;
            self.cedges.push(CorrEdge {
                patch: kk as usize,
                frame: q.slot as usize,
            });
            self.ii.push(q.frame_id);
            self.jj.push(q.frame_id);
            self.kk.push(kk);
        }
        if self.delta_scratch.len() < 2 * p {
            self.delta_scratch.resize(2 * p, 0.0);
        }
        let mut delta = std::mem::take(&mut self.delta_scratch);
        // Two passes at the same coordinates; the second pass's weight is the one used (§8.2).
        let s = StateSet::Stereo;
        let r = self
            .run_update(s, first_row, coords, &mut delta[..2 * p], weight, true)
            .and_then(|()| {
                self.run_update(s, first_row, coords, &mut delta[..2 * p], weight, true)
            });
        self.delta_scratch = delta;
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::{NetDims, StateDict, Uniforms};

    fn grid(rng: &mut SplitMix64, n: usize) -> Vec<f32> {
        (0..n)
            .map(|_| {
                let u = rng.next_uniform();
                if u < 0.3 { (u * 8.0 - 1.0) as f32 } else { 0.0 }
            })
            .collect()
    }

    /// The two-core stereo encode (called directly, so it runs even where the pool has one
    /// thread) stores exactly what the serial left and right passes store, frame after frame.
    #[test]
    fn parallel_stereo_encode_matches_the_serial_passes_bit_for_bit() {
        let lite = NetDims {
            dim: 16,
            dim_fnet: 32,
            dim_inet: 64,
            ..NetDims::OFFICIAL
        };
        let net = DevoNet::from_state_dict(&StateDict::random(lite, 11)).unwrap();
        let (w, h, m, slots) = (96, 64, 8, 3);
        let mut serial = DevoFrontEnd::new(net.clone(), Threads::Single, 5);
        let mut par = DevoFrontEnd::new(net, Threads::All, 5);
        assert_eq!(
            serial.prepare(w, h, m, slots).unwrap(),
            par.prepare(w, h, m, slots).unwrap()
        );
        assert!(!serial.parallel_stereo());
        let mut rng = SplitMix64(9);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
        for frame in 0..4u32 {
            let (l, r) = (grid(&mut rng, 5 * w * h), grid(&mut rng, 5 * w * h));
            let slot = frame % slots as u32;
            let (mut cs, mut cp) = (vec![[0.0f32; 2]; m], vec![[0.0f32; 2]; m]);
            serial.encode_stereo(slot, 0, &l, &r, &mut cs).unwrap();
            par.encode_stereo_parallel(slot as usize, &l, &r, &mut cp)
                .unwrap();
            assert_eq!(cs, cp, "frame {frame}: centres");
            assert_eq!(bits(&serial.gmap), bits(&par.gmap), "frame {frame}: gmap");
            assert_eq!(bits(&serial.imap), bits(&par.imap), "frame {frame}: imap");
            let s = slot as usize;
            // Debug prints every float in its shortest round-trip form: equal text, equal bits.
            for (a, b) in [
                (&serial.slots[s].left, &par.slots[s].left),
                (&serial.slots[s].right, &par.slots[s].right),
            ] {
                assert_eq!(format!("{a:?}"), format!("{b:?}"), "frame {frame}: pyramid");
            }
        }
        // And through the public calls that read them: block-matching scores on the right maps.
        let patches: Vec<PatchRef> = (0..m as u32)
            .map(|p| PatchRef {
                slot: 1,
                patch: p,
                frame_id: 1,
                centre: [10.0 + p as f32, 8.0],
            })
            .collect();
        let offsets = [0.0, 1.5, 3.0];
        let (mut ss, mut sp) = (vec![0.0; m * 3], vec![1.0; m * 3]);
        serial.stereo_scores(&patches, &offsets, &mut ss).unwrap();
        par.stereo_scores(&patches, &offsets, &mut sp).unwrap();
        assert_eq!(bits(&ss), bits(&sp));
        // A bad slot is an error, not a panic.
        let (l, r) = (vec![0.0; 5 * w * h], vec![0.0; 5 * w * h]);
        let mut c = vec![[0.0f32; 2]; m];
        assert!(par.encode_stereo_parallel(7, &l, &r, &mut c).is_err());
    }
}
