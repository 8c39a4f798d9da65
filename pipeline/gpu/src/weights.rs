//! Network weights on the GPU, pulled by key from a state dict that `pipeline`'s
//! [`DevoNet::from_state_dict`](pipeline::net::DevoNet::from_state_dict) has already validated.

use pipeline::net::{NetDims, StateDict};

use crate::GpuError;
use crate::ctx::Gpu;

/// One convolution's weights (`[cout][cin·k·k]`) and bias on the device.
pub(crate) struct ConvW {
    pub w: wgpu::Buffer,
    pub b: wgpu::Buffer,
    pub cout: usize,
    pub cin: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
}

impl ConvW {
    pub fn out_size(&self, h: usize, w: usize) -> (usize, usize) {
        (
            (h + 2 * self.pad - self.k) / self.stride + 1,
            (w + 2 * self.pad - self.k) / self.stride + 1,
        )
    }
}

/// A residual block.
pub(crate) struct BlockW {
    pub conv1: ConvW,
    pub conv2: ConvW,
    pub down: Option<ConvW>,
}

/// `BasicEncoder4Evs`.
pub(crate) struct EncoderW {
    pub instance_norm: bool,
    pub conv1: ConvW,
    pub layer1: [BlockW; 2],
    pub layer2: [BlockW; 2],
    pub conv2: ConvW,
}

/// A Linear layer `[out][in]` + bias on the device.
pub(crate) struct LinW {
    pub w: wgpu::Buffer,
    pub b: wgpu::Buffer,
    pub d_in: usize,
    pub d_out: usize,
}

/// LayerNorm affine parameters.
pub(crate) struct LnW {
    pub w: wgpu::Buffer,
    pub b: wgpu::Buffer,
}

/// The update operator (network.md §7).
pub(crate) struct UpdateW {
    pub corr0: LinW,
    pub corr2: LinW,
    pub corr_ln: LnW,
    pub corr5: LinW,
    pub norm: LnW,
    pub c1: [LinW; 2],
    pub c2: [LinW; 2],
    /// `[g | f]` stacked, then `h`, for agg_kk and agg_ij.
    pub agg: [(LinW, LinW); 2],
    pub gru_ln: [LnW; 2],
    /// `[gate.0 | res.0]` stacked, then `res.2`.
    pub gru: [(LinW, LinW); 2],
    /// `[d.1 rows | w.1 rows]` `[4][dim]` and bias `[4]`.
    pub heads: (wgpu::Buffer, wgpu::Buffer),
}

/// Every weight of the network.
pub(crate) struct NetW {
    pub fnet: EncoderW,
    pub inet: EncoderW,
    pub scorer: [ConvW; 4],
    pub update: UpdateW,
}

struct Get<'a> {
    sd: &'a StateDict,
    gpu: &'a Gpu,
}

impl Get<'_> {
    fn host(&self, key: &str) -> Result<&[f32], GpuError> {
        self.sd
            .tensors
            .get(key)
            .map(|t| t.data.as_slice())
            .ok_or_else(|| GpuError::Weights(format!("missing key {key}")))
    }

    fn dev(&self, key: &str, scale: f32) -> Result<wgpu::Buffer, GpuError> {
        let v = self.host(key)?;
        if scale == 1.0 {
            self.gpu.buf(key, v.len(), Some(v))
        } else {
            let s: Vec<f32> = v.iter().map(|x| x * scale).collect();
            self.gpu.buf(key, s.len(), Some(&s))
        }
    }

    fn conv(&self, p: &str, stride: usize, pad: usize, scale: f32) -> Result<ConvW, GpuError> {
        let t = &self.sd.tensors[&format!("{p}.weight")];
        Ok(ConvW {
            w: self.dev(&format!("{p}.weight"), scale)?,
            b: self.dev(&format!("{p}.bias"), scale)?,
            cout: t.shape[0],
            cin: t.shape[1],
            k: t.shape[2],
            stride,
            pad,
        })
    }

    fn encoder(&self, p: &str, instance_norm: bool) -> Result<EncoderW, GpuError> {
        let block = |q: String, stride: usize| -> Result<BlockW, GpuError> {
            Ok(BlockW {
                conv1: self.conv(&format!("{q}.conv1"), stride, 1, 1.0)?,
                conv2: self.conv(&format!("{q}.conv2"), 1, 1, 1.0)?,
                down: if stride != 1 {
                    Some(self.conv(&format!("{q}.downsample.0"), stride, 0, 1.0)?)
                } else {
                    None
                },
            })
        };
        Ok(EncoderW {
            instance_norm,
            conv1: self.conv(&format!("{p}.conv1"), 2, 3, 1.0)?,
            layer1: [
                block(format!("{p}.layer1.0"), 1)?,
                block(format!("{p}.layer1.1"), 1)?,
            ],
            layer2: [
                block(format!("{p}.layer2.0"), 2)?,
                block(format!("{p}.layer2.1"), 1)?,
            ],
            // fmap = fnet(V)/4 (network.md §2.2), folded into the last conv as on the CPU.
            conv2: self.conv(&format!("{p}.conv2"), 1, 0, 0.25)?,
        })
    }

    fn lin_host(&self, keys: &[&str]) -> Result<(Vec<f32>, Vec<f32>, usize, usize), GpuError> {
        let (mut w, mut b, mut d_out, mut d_in) = (Vec::new(), Vec::new(), 0, 0);
        for k in keys {
            let t = &self.sd.tensors[&format!("update.{k}.weight")];
            d_out += t.shape[0];
            d_in = t.shape[1];
            w.extend_from_slice(&t.data);
            b.extend_from_slice(self.host(&format!("update.{k}.bias"))?);
        }
        Ok((w, b, d_out, d_in))
    }

    fn lin(&self, keys: &[&str]) -> Result<LinW, GpuError> {
        let (w, b, d_out, d_in) = self.lin_host(keys)?;
        Ok(LinW {
            w: self.gpu.buf(keys[0], w.len(), Some(&w))?,
            b: self.gpu.buf(keys[0], b.len(), Some(&b))?,
            d_in,
            d_out,
        })
    }

    fn ln(&self, k: &str) -> Result<LnW, GpuError> {
        Ok(LnW {
            w: self.dev(&format!("update.{k}.weight"), 1.0)?,
            b: self.dev(&format!("update.{k}.bias"), 1.0)?,
        })
    }
}

impl NetW {
    pub(crate) fn upload(gpu: &Gpu, sd: &StateDict, _dims: NetDims) -> Result<NetW, GpuError> {
        let g = Get { sd, gpu };
        let (hw, hb, _, _) = g.lin_host(&["d.1", "w.1"])?;
        let update = UpdateW {
            corr0: g.lin(&["corr.0"])?,
            corr2: g.lin(&["corr.2"])?,
            corr_ln: g.ln("corr.3")?,
            corr5: g.lin(&["corr.5"])?,
            norm: g.ln("norm")?,
            c1: [g.lin(&["c1.0"])?, g.lin(&["c1.2"])?],
            c2: [g.lin(&["c2.0"])?, g.lin(&["c2.2"])?],
            agg: [
                (g.lin(&["agg_kk.g", "agg_kk.f"])?, g.lin(&["agg_kk.h"])?),
                (g.lin(&["agg_ij.g", "agg_ij.f"])?, g.lin(&["agg_ij.h"])?),
            ],
            gru_ln: [g.ln("gru.0")?, g.ln("gru.2")?],
            gru: [
                (
                    g.lin(&["gru.1.gate.0", "gru.1.res.0"])?,
                    g.lin(&["gru.1.res.2"])?,
                ),
                (
                    g.lin(&["gru.3.gate.0", "gru.3.res.0"])?,
                    g.lin(&["gru.3.res.2"])?,
                ),
            ],
            heads: (
                gpu.buf("heads.w", hw.len(), Some(&hw))?,
                gpu.buf("heads.b", hb.len(), Some(&hb))?,
            ),
        };
        Ok(NetW {
            fnet: g.encoder("patchify.fnet", true)?,
            inet: g.encoder("patchify.inet", false)?,
            scorer: [
                g.conv("patchify.scorer.scorer.0", 1, 0, 1.0)?,
                g.conv("patchify.scorer.scorer.2", 1, 0, 1.0)?,
                g.conv("patchify.scorer.scorer.4", 1, 0, 1.0)?,
                g.conv("patchify.scorer.scorer.6", 1, 0, 1.0)?,
            ],
            update,
        })
    }
}
