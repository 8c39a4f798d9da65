//! [`GpuFrontEnd`]: the tracker's [`FrontEnd`] on the GPU engine. Left and right pyramids of
//! every feature slot and every slot's matching patches live on the device; per frame the voxel
//! grids go up and the score map comes down (patch selection runs on the CPU, as in
//! [`DevoFrontEnd`](pipeline::track::DevoFrontEnd)) and the centres of the new patches go up.
//! The context vectors of every patch stay in a device store (the update gathers its `inp` rows
//! there), and so do the recurrent states: one device bank per [`StateSet`], rebuilt on the
//! device when the tracker adds, drops or reorders edges ([`FrontEnd::remap_states`]: a buffer
//! clear for appends, else a 4-byte-per-row map and one gather kernel). Per update call only the
//! edge arrays and coordinates go up and only the heads (`delta`, `weight`) come down. Block
//! matching generates its candidates on the device from 16 bytes per patch (patch, slot, centre;
//! the offset list once) and reduces them there too ([`FrontEnd::stereo_best`]): one winner and
//! its two sub-pixel neighbours come back per patch. The stereo refinement's second operator
//! pass reuses the first's edge arrays and coordinates on the device. [`GpuFrontEnd::traffic`] counts the bytes.

use pipeline::net::{CorrEdge, DevoNet, Edges, PatchSelector, SplitMix64, StateDict};
use pipeline::track::{
    EdgeRef, FeatureGrid, FrontEnd, FrontEndError, HostStates, PatchRef, StateSet, StereoBest,
};

use crate::{BmSearch, GpuConfig, GpuEngine, GpuError, NetRows, StatesId, Traffic};

impl From<GpuError> for FrontEndError {
    fn from(e: GpuError) -> FrontEndError {
        match e {
            GpuError::Net(n) => FrontEndError::Net(n),
            other => FrontEndError::Other(other.to_string()),
        }
    }
}

/// [`FrontEnd`] on a [`GpuEngine`] (opened in [`FrontEnd::prepare`], once the image size is
/// known). Ring slots `0..slots` hold the left pyramids, `slots..2·slots` the right ones; patch
/// `slot·M + p` of the device store is patch `p` of `slot`.
pub struct GpuFrontEnd {
    sd: StateDict,
    net: DevoNet,
    engine: Option<GpuEngine>,
    max_edges: usize,
    rng: SplitMix64,
    selector: PatchSelector,
    m: usize,
    slots: usize,
    grid: FeatureGrid,
    scores: Vec<f32>,
    /// Context vectors on the host (`[slots·M][dim]`), only when
    /// [`GpuFrontEnd::set_resident_context`] turned the device store off.
    host_context: bool,
    imap: Vec<f32>,
    inp: Vec<f32>,
    cedges: Vec<CorrEdge>,
    ii: Vec<i64>,
    jj: Vec<i64>,
    kk: Vec<i64>,
    bm_coords: Vec<f32>,
    bm_searches: Vec<BmSearch>,
    /// `false`: the stereo refinement's second pass uploads its edges and coordinates again.
    repeat_refine: bool,
    /// `false`: block matching as before the device candidates (every candidate's coordinates
    /// and edge go up, every score comes down, the host reduces).
    device_bm: bool,
    delta_scratch: Vec<f32>,
    /// The device state banks, per [`StateSet::index`] (opened in [`FrontEnd::prepare`]).
    banks: Option<[StatesId; 3]>,
    /// The recurrent states on the host instead, only when
    /// [`GpuFrontEnd::set_resident_states`] turned the device banks off.
    host_states: Option<HostStates>,
}

impl GpuFrontEnd {
    /// A front end for the network of `sd` (validated here, as on the CPU); `seed` seeds patch
    /// selection exactly as [`DevoFrontEnd::new`](pipeline::track::DevoFrontEnd::new) does, so
    /// both backends select the same patches from the same scores. `max_edges` sizes the
    /// device's edge buffers (they grow once past it).
    pub fn new(sd: StateDict, seed: u64, max_edges: usize) -> Result<GpuFrontEnd, GpuError> {
        let net = DevoNet::from_state_dict(&sd).map_err(|e| GpuError::Weights(e.to_string()))?;
        let dim = net.dims().dim_inet;
        Ok(GpuFrontEnd {
            sd,
            net,
            engine: None,
            max_edges,
            rng: SplitMix64(seed),
            selector: PatchSelector::new(),
            m: 0,
            slots: 0,
            grid: FeatureGrid {
                h: 0,
                w: 0,
                hidden_dim: dim,
            },
            scores: Vec::new(),
            host_context: false,
            imap: Vec::new(),
            inp: Vec::new(),
            cedges: Vec::new(),
            ii: Vec::new(),
            jj: Vec::new(),
            kk: Vec::new(),
            bm_coords: Vec::new(),
            bm_searches: Vec::new(),
            device_bm: true,
            repeat_refine: true,
            delta_scratch: Vec::new(),
            banks: None,
            host_states: None,
        })
    }

    /// `false` (before [`FrontEnd::prepare`]): the recurrent states live on the host and cross
    /// to the device and back on every update call, as before the device banks; the results
    /// are the same (the comparison and the traffic measurement use it). Default `true`.
    pub fn set_resident_states(&mut self, resident: bool) {
        self.host_states = (!resident).then(|| HostStates::new(self.grid.hidden_dim));
    }

    /// Reads rows `first..first + out.len() / hidden_dim` of state set `set` (from the device,
    /// or the host with the banks off): tests and diagnostics.
    pub fn read_states(
        &mut self,
        set: StateSet,
        first: usize,
        out: &mut [f32],
    ) -> Result<(), FrontEndError> {
        if let Some(h) = &self.host_states {
            let d = h.dim();
            let src = h
                .get(set)
                .get(first * d..first * d + out.len())
                .ok_or_else(|| {
                    FrontEndError::Other(format!("{set:?} states: rows past the set"))
                })?;
            out.copy_from_slice(src);
            return Ok(());
        }
        let id = self.bank(set)?;
        Ok(self.eng()?.read_states(id, first, out)?)
    }

    /// Rows of state set `set`.
    pub fn state_rows(&self, set: StateSet) -> Result<usize, FrontEndError> {
        match (&self.host_states, &self.engine) {
            (Some(h), _) => Ok(h.rows(set)),
            (None, Some(e)) => Ok(e.state_rows(self.bank(set)?)?),
            (None, None) => Err(FrontEndError::Other(
                "GPU front end used before prepare".into(),
            )),
        }
    }

    fn bank(&self, set: StateSet) -> Result<StatesId, FrontEndError> {
        self.banks
            .map(|b| b[set.index()])
            .ok_or_else(|| FrontEndError::Other("GPU front end used before prepare".into()))
    }

    /// `false` (before [`FrontEnd::prepare`]): the context vectors of new patches come down to
    /// the host and each update uploads its edges' rows, as before the device store; the results
    /// are the same (the comparison and the traffic measurement use it). Default `true`.
    pub fn set_resident_context(&mut self, resident: bool) {
        self.host_context = !resident;
    }

    /// `false`: block matching uploads every candidate's coordinates and edge, reads back every
    /// score and reduces on the host, as before the device-generated candidates; the results
    /// are the same (the comparison and the traffic measurement use it). Default `true`.
    pub fn set_device_block_matching(&mut self, device: bool) {
        self.device_bm = device;
    }

    /// `false`: the stereo refinement's second pass sends its edge arrays and coordinates up
    /// again, as before [`GpuEngine::repeat_update`]; the results are the same (the comparison
    /// and the traffic measurement use it). Default `true`.
    pub fn set_repeat_refine(&mut self, repeat: bool) {
        self.repeat_refine = repeat;
    }

    /// Bytes uploaded to and read back from the device so far (zero before
    /// [`FrontEnd::prepare`]).
    pub fn traffic(&self) -> Traffic {
        self.engine
            .as_ref()
            .map_or(Traffic::default(), GpuEngine::traffic)
    }

    /// The engine, once [`FrontEnd::prepare`] has opened it.
    pub fn engine(&self) -> Option<&GpuEngine> {
        self.engine.as_ref()
    }

    fn eng(&mut self) -> Result<&mut GpuEngine, FrontEndError> {
        self.engine
            .as_mut()
            .ok_or_else(|| FrontEndError::Other("GPU front end used before prepare".into()))
    }

    fn check_slot(&self, slot: u32) -> Result<usize, FrontEndError> {
        let s = slot as usize;
        if s >= self.slots {
            return Err(FrontEndError::Other(format!(
                "feature slot {slot} ≥ {} slots",
                self.slots
            )));
        }
        Ok(s)
    }

    /// The device searches of `patches` (the right map of each patch's own frame).
    fn searches(&mut self, patches: &[PatchRef]) -> Result<(), FrontEndError> {
        self.bm_searches.clear();
        for q in patches {
            self.check_slot(q.slot)?;
            self.bm_searches.push(BmSearch {
                patch: q.slot as usize * self.m + q.patch as usize,
                frame: self.slots + q.slot as usize,
                centre: q.centre,
            });
        }
        Ok(())
    }

    /// Runs correlation + update on the device for the edges in `cedges` (their `inp` rows
    /// gathered on the device, or on the host with the store off), on rows `first..` of `set`.
    /// `repeat`: the previous call again, at the same edges and coordinates, which are still on
    /// the device ([`GpuEngine::repeat_update`]; nothing but host-side states goes up).
    fn run(
        &mut self,
        set: StateSet,
        first: usize,
        coords: &[f32],
        delta: &mut [f32],
        weight: &mut [f32],
        repeat: bool,
    ) -> Result<(), FrontEndError> {
        let e = self.cedges.len();
        let d = self.grid.hidden_dim;
        if self.host_context && !repeat {
            if self.inp.len() < e * d {
                self.inp.resize(e * d, 0.0);
            }
            for (i, edge) in self.cedges.iter().enumerate() {
                let src = self
                    .imap
                    .get(edge.patch * d..(edge.patch + 1) * d)
                    .ok_or_else(|| {
                        FrontEndError::Other(format!("patch {} outside the store", edge.patch))
                    })?;
                self.inp[i * d..(i + 1) * d].copy_from_slice(src);
            }
        }
        let mut host_states = self.host_states.take();
        let net = match &mut host_states {
            Some(h) => h.rows_mut(set, first, e).map(NetRows::Host),
            None => self
                .bank(set)
                .map(|states| NetRows::Device { states, first }),
        };
        let r = net.and_then(|net| {
            let edges = Edges {
                ii: &self.ii,
                jj: &self.jj,
                kk: &self.kk,
            };
            let inp = self.host_context.then(|| &self.inp[..e * d]);
            let engine = self
                .engine
                .as_mut()
                .ok_or_else(|| FrontEndError::Other("GPU front end used before prepare".into()))?;
            if repeat {
                return Ok(engine.repeat_update(net, delta, weight)?);
            }
            Ok(engine.correlate_and_update_with(
                net,
                inp,
                &self.cedges,
                coords,
                edges,
                delta,
                weight,
            )?)
        });
        self.host_states = host_states;
        r
    }
}

impl FrontEnd for GpuFrontEnd {
    fn prepare(
        &mut self,
        width: usize,
        height: usize,
        patches_per_frame: usize,
        slots: usize,
    ) -> Result<FeatureGrid, FrontEndError> {
        let cfg = GpuConfig {
            height,
            width,
            ring: 2 * slots,
            max_patches: slots * patches_per_frame,
            max_new_patches: patches_per_frame,
            max_edges: self.max_edges.max(1),
        };
        let engine = GpuEngine::new(&self.sd, cfg)?;
        let (h, w) = engine.feature_size();
        let d = self.net.dims().dim_inet;
        self.grid = FeatureGrid {
            h,
            w,
            hidden_dim: d,
        };
        self.m = patches_per_frame;
        self.slots = slots;
        self.imap = if self.host_context {
            vec![0.0; slots * patches_per_frame * d]
        } else {
            Vec::new()
        };
        let mut engine = engine;
        if self.host_states.is_some() {
            self.host_states = Some(HostStates::new(d));
            self.banks = None;
        } else {
            self.banks = Some([
                engine.new_states(self.max_edges.max(1))?,
                engine.new_states(slots * patches_per_frame)?,
                engine.new_states(patches_per_frame)?,
            ]);
        }
        self.engine = Some(engine);
        Ok(self.grid)
    }

    fn encode_left(
        &mut self,
        slot: u32,
        _t_us: i64,
        voxels: &[f32],
        centres: &mut [[f32; 2]],
    ) -> Result<(), FrontEndError> {
        let s = self.check_slot(slot)?;
        let (m, d) = (self.m, self.grid.hidden_dim);
        let mut scores = std::mem::take(&mut self.scores);
        let r = self.eng()?.encode_frame(voxels, true, s, &mut scores);
        self.scores = scores;
        r?;
        let (sh, sw) = self.eng()?.score_size();
        if centres.len() < m {
            return Err(FrontEndError::Other(format!(
                "{} centres for {m} patches",
                centres.len()
            )));
        }
        self.selector
            .select(&self.scores, sh, sw, m, &mut self.rng, &mut centres[..m])?;
        let engine = self
            .engine
            .as_mut()
            .ok_or_else(|| FrontEndError::Other("GPU front end used before prepare".into()))?;
        if self.host_context {
            engine.patchify(
                s,
                &centres[..m],
                s * m,
                &mut self.imap[s * m * d..(s + 1) * m * d],
            )?;
        } else {
            engine.patchify_resident(s, &centres[..m], s * m)?;
        }
        Ok(())
    }

    fn encode_right(&mut self, slot: u32, voxels: &[f32]) -> Result<(), FrontEndError> {
        let s = self.check_slot(slot)?;
        let right = self.slots + s;
        let mut scores = std::mem::take(&mut self.scores);
        let r = self.eng()?.encode_frame(voxels, false, right, &mut scores);
        self.scores = scores;
        Ok(r?)
    }

    fn remap_states(&mut self, set: StateSet, map: &[u32]) -> Result<(), FrontEndError> {
        if let Some(h) = &mut self.host_states {
            return h.remap(set, map);
        }
        let id = self.bank(set)?;
        Ok(self.eng()?.remap_states(id, map)?)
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
        self.cedges.clear();
        self.ii.clear();
        self.jj.clear();
        self.kk.clear();
        for e in edges {
            self.check_slot(e.source_slot)?;
            self.check_slot(e.target_slot)?;
            let kk = e.kk(m);
            self.cedges.push(CorrEdge {
                patch: kk as usize,
                frame: e.target_slot as usize,
            });
            self.ii.push(e.ii);
            self.jj.push(e.jj);
            self.kk.push(kk);
        }
        self.run(set, 0, coords, delta, weight, false)
    }

    fn stereo_scores(
        &mut self,
        patches: &[PatchRef],
        offsets: &[f32],
        scores: &mut [f32],
    ) -> Result<(), FrontEndError> {
        let m = self.m;
        let n = offsets.len();
        if scores.len() < patches.len() * n {
            return Err(FrontEndError::Other(format!(
                "{} scores for {} patches × {n} offsets",
                scores.len(),
                patches.len()
            )));
        }
        if self.device_bm {
            self.searches(patches)?;
            let engine = self
                .engine
                .as_mut()
                .ok_or_else(|| FrontEndError::Other("GPU front end used before prepare".into()))?;
            engine.block_match_scores(
                &self.bm_searches,
                offsets,
                &mut scores[..patches.len() * n],
            )?;
            return Ok(());
        }
        self.cedges.clear();
        self.bm_coords.clear();
        for q in patches {
            self.check_slot(q.slot)?;
            let kk = q.slot as usize * m + q.patch as usize;
            for &o in offsets {
                self.cedges.push(CorrEdge {
                    patch: kk,
                    frame: self.slots + q.slot as usize,
                });
                // Only the centre pixel is scored; non-finite coordinates give zeros elsewhere.
                let base = self.bm_coords.len();
                self.bm_coords.resize(base + 18, f32::NAN);
                self.bm_coords[base + 4] = q.centre[0] - o;
                self.bm_coords[base + 9 + 4] = q.centre[1];
            }
        }
        let e = self.cedges.len();
        let engine = self
            .engine
            .as_mut()
            .ok_or_else(|| FrontEndError::Other("GPU front end used before prepare".into()))?;
        // Only the centre pixel of each candidate's 3×3 correlation comes back.
        engine.correlation_r0_centres(&self.cedges, &self.bm_coords, &mut scores[..e])?;
        Ok(())
    }

    fn stereo_best(
        &mut self,
        patches: &[PatchRef],
        offsets: &[f32],
        step: usize,
        scratch: &mut Vec<f32>,
        out: &mut [StereoBest],
    ) -> Result<(), FrontEndError> {
        let p = patches.len();
        if out.len() < p {
            return Err(FrontEndError::Other(format!(
                "{} block-matching results for {p} patches",
                out.len()
            )));
        }
        if !self.device_bm {
            let n = offsets.len();
            scratch.resize(p * n, 0.0);
            self.stereo_scores(patches, offsets, scratch)?;
            for (q, b) in out[..p].iter_mut().enumerate() {
                *b = StereoBest::of(&scratch[q * n..(q + 1) * n], step);
            }
            return Ok(());
        }
        self.searches(patches)?;
        let engine = self
            .engine
            .as_mut()
            .ok_or_else(|| FrontEndError::Other("GPU front end used before prepare".into()))?;
        engine.block_match_best(&self.bm_searches, offsets, step, &mut out[..p])?;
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
        self.cedges.clear();
        self.ii.clear();
        self.jj.clear();
        self.kk.clear();
        for q in patches {
            self.check_slot(q.slot)?;
            let kk = q.slot as i64 * m as i64 + q.patch as i64;
            self.cedges.push(CorrEdge {
                patch: kk as usize,
                frame: self.slots + q.slot as usize,
            });
            self.ii.push(q.frame_id);
            self.jj.push(q.frame_id);
            self.kk.push(kk);
        }
        if self.delta_scratch.len() < 2 * p {
            self.delta_scratch.resize(2 * p, 0.0);
        }
        let mut delta = std::mem::take(&mut self.delta_scratch);
        // Two passes at the same coordinates; the second pass's weight is the one used. The
        // second reuses the first's edge arrays and coordinates on the device.
        let s = StateSet::Stereo;
        let r = self
            .run(s, first_row, coords, &mut delta[..2 * p], weight, false)
            .and_then(|()| {
                self.run(
                    s,
                    first_row,
                    coords,
                    &mut delta[..2 * p],
                    weight,
                    self.repeat_refine,
                )
            });
        self.delta_scratch = delta;
        r
    }
}
