//! The whole network (`eVONet`): weights validated against the state-dict layout of
//! spec/network.md §8.2 with dimensions inferred from the tensors, and the per-frame encoder pass.

use std::collections::BTreeSet;

use super::conv::Conv2d;
use super::encoder::{Encoder, EncoderScratch, Norm, ResBlock, Scorer, ScorerScratch};
use super::gemm::Threads;
use super::tensors::{DType, SourceFormat, StateDict, Tensor};
use super::update::UpdateWeights;
use super::{NetError, WeightsError};

/// Network sizes, inferred from the weights (official: bins 5, dim 32, fnet 128, inet 384).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct NetDims {
    /// Voxel bins (input channels).
    pub bins: usize,
    /// Encoder base width (`conv1` output channels; layer2 has twice as many).
    pub dim: usize,
    /// Matching-feature channels (fnet output).
    pub dim_fnet: usize,
    /// Context-feature channels (inet output) = update-operator hidden size.
    pub dim_inet: usize,
    /// Correlation features per edge (882 = 2 levels · 7·7 window · 3·3 patch).
    pub corr_dim: usize,
}

impl NetDims {
    /// The official DEVO sizes.
    pub const OFFICIAL: NetDims = NetDims {
        bins: 5,
        dim: 32,
        dim_fnet: 128,
        dim_inet: 384,
        corr_dim: 882,
    };
}

/// Facts about a loaded network (`sdevo net info`).
#[derive(Clone, Debug, PartialEq)]
pub struct NetInfo {
    /// Inferred sizes.
    pub dims: NetDims,
    /// Parameters per module: fnet, inet, scorer, update.
    pub params: [usize; 4],
    /// Tensors in the file (after dropping `update.lmbda`).
    pub tensors: usize,
    /// Element types in the file.
    pub dtypes: Vec<DType>,
    /// Container format.
    pub format: SourceFormat,
}

impl NetInfo {
    /// Total parameter count.
    pub fn total_params(&self) -> usize {
        self.params.iter().sum()
    }
}

/// `(rows, cols)`.
type Size = (usize, usize);

/// The DEVO network's weights, ready to run on the CPU.
#[derive(Clone, Debug)]
pub struct DevoNet {
    pub(crate) dims: NetDims,
    pub(crate) fnet: Encoder,
    pub(crate) inet: Encoder,
    pub(crate) scorer: Scorer,
    pub(crate) update: UpdateWeights,
    info: NetInfo,
}

/// Pulls tensors out of a state dict by key, checking shapes and remembering which keys were used.
pub(crate) struct Take<'a> {
    sd: &'a StateDict,
    used: BTreeSet<&'a str>,
}

impl<'a> Take<'a> {
    pub(crate) fn get(&mut self, key: &str, shape: &[usize]) -> Result<Vec<f32>, WeightsError> {
        let (k, t): (&'a String, &'a Tensor) =
            self.sd
                .tensors
                .get_key_value(key)
                .ok_or_else(|| WeightsError::MissingKey {
                    key: key.to_string(),
                })?;
        if t.shape != shape {
            return Err(WeightsError::ShapeMismatch {
                key: key.to_string(),
                expected: shape.to_vec(),
                found: t.shape.clone(),
            });
        }
        self.used.insert(k.as_str());
        Ok(t.data.clone())
    }

    fn shape(&self, key: &str, rank: usize) -> Result<&'a [usize], WeightsError> {
        let t = self
            .sd
            .tensors
            .get(key)
            .ok_or_else(|| WeightsError::MissingKey {
                key: key.to_string(),
            })?;
        if t.shape.len() != rank {
            return Err(WeightsError::BadRank {
                key: key.to_string(),
                expected: rank,
                found: t.shape.clone(),
            });
        }
        Ok(&t.shape)
    }

    fn conv(
        &mut self,
        prefix: &str,
        cout: usize,
        cin: usize,
        k: usize,
        stride: usize,
        pad: usize,
    ) -> Result<Conv2d, WeightsError> {
        let weight = self.get(&format!("{prefix}.weight"), &[cout, cin, k, k])?;
        let bias = self.get(&format!("{prefix}.bias"), &[cout])?;
        Ok(Conv2d::new(cout, cin, k, stride, pad, weight, bias))
    }

    fn encoder(
        &mut self,
        p: &str,
        norm: Norm,
        bins: usize,
        dim: usize,
        out: usize,
    ) -> Result<Encoder, WeightsError> {
        let block = |t: &mut Self,
                     q: String,
                     cin: usize,
                     cout: usize,
                     stride: usize|
         -> Result<ResBlock, WeightsError> {
            Ok(ResBlock {
                conv1: t.conv(&format!("{q}.conv1"), cout, cin, 3, stride, 1)?,
                conv2: t.conv(&format!("{q}.conv2"), cout, cout, 3, 1, 1)?,
                down: if stride != 1 {
                    Some(t.conv(&format!("{q}.downsample.0"), cout, cin, 1, stride, 0)?)
                } else {
                    None
                },
            })
        };
        let conv1 = self.conv(&format!("{p}.conv1"), dim, bins, 7, 2, 3)?;
        let layer1 = [
            block(self, format!("{p}.layer1.0"), dim, dim, 1)?,
            block(self, format!("{p}.layer1.1"), dim, dim, 1)?,
        ];
        let layer2 = [
            block(self, format!("{p}.layer2.0"), dim, 2 * dim, 2)?,
            block(self, format!("{p}.layer2.1"), 2 * dim, 2 * dim, 1)?,
        ];
        let mut conv2 = self.conv(&format!("{p}.conv2"), out, 2 * dim, 1, 1, 0)?;
        // fmap = fnet(V)/4 (network.md §2.2), folded into the last conv; exact in fp32.
        conv2.scale(0.25);
        Ok(Encoder {
            norm,
            conv1,
            layer1,
            layer2,
            conv2,
        })
    }
}

fn count(e: &Encoder) -> usize {
    let c = |c: &Conv2d| c.weight.len() + c.bias.len();
    let b = |b: &ResBlock| c(&b.conv1) + c(&b.conv2) + b.down.as_ref().map_or(0, c);
    c(&e.conv1)
        + e.layer1.iter().map(b).sum::<usize>()
        + e.layer2.iter().map(b).sum::<usize>()
        + c(&e.conv2)
}

impl DevoNet {
    /// Builds the network from a state dict (keys of network.md §8.2, `patchify.` and `update.`
    /// prefixes), inferring the sizes from `fnet.conv1`, `fnet.conv2`, `inet.conv2` and
    /// `update.corr.0`. Loading is strict: a missing key, a key of the wrong shape or an unexpected
    /// key is an error that names it.
    pub fn from_state_dict(sd: &StateDict) -> Result<DevoNet, WeightsError> {
        let mut t = Take {
            sd,
            used: BTreeSet::new(),
        };
        let c1 = t.shape("patchify.fnet.conv1.weight", 4)?;
        let (dim, bins) = (c1[0], c1[1]);
        let dim_fnet = t.shape("patchify.fnet.conv2.weight", 4)?[0];
        let dim_inet = t.shape("patchify.inet.conv2.weight", 4)?[0];
        let corr_dim = t.shape("update.corr.0.weight", 2)?[1];
        let dims = NetDims {
            bins,
            dim,
            dim_fnet,
            dim_inet,
            corr_dim,
        };
        if corr_dim != NetDims::OFFICIAL.corr_dim {
            return Err(WeightsError::ShapeMismatch {
                key: "update.corr.0.weight".into(),
                expected: vec![dim_inet, NetDims::OFFICIAL.corr_dim],
                found: sd.tensors["update.corr.0.weight"].shape.clone(),
            });
        }
        let fnet = t.encoder("patchify.fnet", Norm::Instance, bins, dim, dim_fnet)?;
        let inet = t.encoder("patchify.inet", Norm::None, bins, dim, dim_inet)?;
        let scorer = Scorer {
            convs: [
                t.conv("patchify.scorer.scorer.0", 8, bins, 3, 1, 0)?,
                t.conv("patchify.scorer.scorer.2", 16, 8, 3, 1, 0)?,
                t.conv("patchify.scorer.scorer.4", 32, 16, 3, 1, 0)?,
                t.conv("patchify.scorer.scorer.6", 1, 32, 3, 1, 0)?,
            ],
        };
        let update = UpdateWeights::take(&mut t, dim_inet, corr_dim)?;
        if let Some(k) = sd.tensors.keys().find(|k| !t.used.contains(k.as_str())) {
            return Err(WeightsError::UnexpectedKey {
                key: k.clone(),
                shape: sd.tensors[k].shape.clone(),
            });
        }
        let sc: usize = scorer
            .convs
            .iter()
            .map(|c| c.weight.len() + c.bias.len())
            .sum();
        let info = NetInfo {
            dims,
            params: [count(&fnet), count(&inet), sc, update.param_count()],
            tensors: sd.tensors.len(),
            dtypes: sd.dtypes(),
            format: sd.format,
        };
        Ok(DevoNet {
            dims,
            fnet,
            inet,
            scorer,
            update,
            info,
        })
    }

    /// Reads and builds in one go from file bytes (`.pth` or safetensors).
    pub fn from_bytes(bytes: &[u8]) -> Result<DevoNet, WeightsError> {
        DevoNet::from_state_dict(&StateDict::from_bytes(bytes)?)
    }

    /// Inferred sizes.
    pub fn dims(&self) -> NetDims {
        self.dims
    }

    /// Sizes, parameter counts and the source of the weights.
    pub fn info(&self) -> &NetInfo {
        &self.info
    }

    /// The update operator's weights.
    pub fn update(&self) -> &UpdateWeights {
        &self.update
    }

    /// Multiply-accumulates of (fnet, inet, scorer) for an `h × w` input.
    pub fn encoder_macs(&self, h: usize, w: usize) -> [u64; 3] {
        [
            self.fnet.macs(h, w),
            self.inet.macs(h, w),
            self.scorer.macs(h, w),
        ]
    }

    /// Multiplies (fnet, inet, scorer) execute on this CPU for an `h × w` input with the paths
    /// chosen (Winograd, space to depth; see `Conv2d::executed_macs`), against the direct
    /// convolution's [`DevoNet::encoder_macs`].
    pub fn encoder_executed_macs(&self, h: usize, w: usize) -> [u64; 3] {
        [
            self.fnet.executed_macs(h, w),
            self.inet.executed_macs(h, w),
            self.scorer.executed_macs(h, w),
        ]
    }

    /// Feature-grid size for an `h × w` voxel grid.
    pub fn feature_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        self.fnet.out_size(h, w)
    }

    /// Score-map size for an `h × w` voxel grid.
    pub fn score_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        self.scorer.out_size(h, w)
    }

    fn check_input(&self, voxels: &[f32], h: usize, w: usize) -> Result<(Size, Size), NetError> {
        let need = self.dims.bins * h * w;
        if voxels.len() != need {
            return Err(NetError::InputShape {
                expected: vec![self.dims.bins, h, w],
                len: voxels.len(),
            });
        }
        let f = self
            .feature_size(h, w)
            .ok_or(NetError::InputTooSmall { h, w })?;
        let s = self
            .score_size(h, w)
            .ok_or(NetError::InputTooSmall { h, w })?;
        Ok((f, s))
    }

    /// Runs the encoders (and, for the left camera, the scorer) on one normalised voxel grid
    /// (`[bins][h][w]`), writing into `out`, which is resized only when the input size changes.
    /// `left = false` runs only fnet (`Patchifier.fmap_only`) and leaves `imap` / `scores` empty.
    pub fn encode(
        &self,
        voxels: &[f32],
        h: usize,
        w: usize,
        left: bool,
        scratch: &mut FrameScratch,
        out: &mut FrameFeatures,
    ) -> Result<(), NetError> {
        let ((fh, fw), (sh, sw)) = self.check_input(voxels, h, w)?;
        out.h = fh;
        out.w = fw;
        let th = scratch.threads;
        out.fmap.resize(self.dims.dim_fnet * fh * fw, 0.0);
        self.fnet
            .forward(voxels, h, w, &mut out.fmap, &mut scratch.enc, th);
        if left {
            out.imap.resize(self.dims.dim_inet * fh * fw, 0.0);
            self.inet
                .forward(voxels, h, w, &mut out.imap, &mut scratch.enc, th);
            out.sh = sh;
            out.sw = sw;
            out.scores.resize(sh * sw, 0.0);
            self.scorer
                .forward(voxels, h, w, &mut out.scores, &mut scratch.scorer, th);
        } else {
            out.imap.clear();
            out.scores.clear();
            out.sh = 0;
            out.sw = 0;
        }
        Ok(())
    }

    /// fnet only (feature map `[dim_fnet][h/4][w/4]`, already ÷4) into `fmap`.
    pub fn run_fnet(
        &self,
        voxels: &[f32],
        h: usize,
        w: usize,
        scratch: &mut FrameScratch,
        fmap: &mut Vec<f32>,
    ) -> Result<(), NetError> {
        let ((fh, fw), _) = self.check_input(voxels, h, w)?;
        fmap.resize(self.dims.dim_fnet * fh * fw, 0.0);
        self.fnet
            .forward(voxels, h, w, fmap, &mut scratch.enc, scratch.threads);
        Ok(())
    }

    /// inet only (context map `[dim_inet][h/4][w/4]`, already ÷4) into `imap`.
    pub fn run_inet(
        &self,
        voxels: &[f32],
        h: usize,
        w: usize,
        scratch: &mut FrameScratch,
        imap: &mut Vec<f32>,
    ) -> Result<(), NetError> {
        let ((fh, fw), _) = self.check_input(voxels, h, w)?;
        imap.resize(self.dims.dim_inet * fh * fw, 0.0);
        self.inet
            .forward(voxels, h, w, imap, &mut scratch.enc, scratch.threads);
        Ok(())
    }

    /// Scorer only (sigmoid score map `[hs][ws]`) into `scores`.
    pub fn run_scorer(
        &self,
        voxels: &[f32],
        h: usize,
        w: usize,
        scratch: &mut FrameScratch,
        scores: &mut Vec<f32>,
    ) -> Result<(), NetError> {
        let (_, (sh, sw)) = self.check_input(voxels, h, w)?;
        scores.resize(sh * sw, 0.0);
        self.scorer
            .forward(voxels, h, w, scores, &mut scratch.scorer, scratch.threads);
        Ok(())
    }
}

/// Reusable buffers of the encoder pass (sized on first use for a given input size, then reused).
#[derive(Debug)]
pub struct FrameScratch {
    enc: EncoderScratch,
    scorer: ScorerScratch,
    threads: Threads,
}

impl FrameScratch {
    /// Empty scratch; `threads` says how many cores one GEMM may use.
    pub fn new(threads: Threads) -> FrameScratch {
        FrameScratch {
            enc: EncoderScratch::default(),
            scorer: ScorerScratch::default(),
            threads,
        }
    }
}

/// Encoder outputs of one frame, planar `[channel][row][col]`.
#[derive(Clone, Debug, Default)]
pub struct FrameFeatures {
    /// Feature-grid height `h`.
    pub h: usize,
    /// Feature-grid width `w`.
    pub w: usize,
    /// `fnet(V)/4`, `[dim_fnet][h][w]`.
    pub fmap: Vec<f32>,
    /// `inet(V)/4`, `[dim_inet][h][w]` (left camera only).
    pub imap: Vec<f32>,
    /// Score-map height.
    pub sh: usize,
    /// Score-map width.
    pub sw: usize,
    /// Sigmoid scores `[sh][sw]` (left camera only).
    pub scores: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_official_weights_have_the_official_parameter_counts() {
        let net = DevoNet::from_state_dict(&StateDict::random(NetDims::OFFICIAL, 1)).unwrap();
        assert_eq!(net.dims(), NetDims::OFFICIAL);
        assert_eq!(net.info().params, [184_576, 201_216, 6_465, 3_004_804]);
        assert_eq!(net.info().tensors, 102);
        // network.md §10.1 MAC counts at 480×640.
        let [f, i, s] = net.encoder_macs(480, 640);
        assert_eq!((f, i), (6_107_136_000, 6_421_708_800));
        assert!((s as f64 - 1.929e9).abs() < 1e6, "{s}");
    }
}
