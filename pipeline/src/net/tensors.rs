//! Named tensors as files hold them: a state dict read from a PyTorch `.pth` or a safetensors file,
//! and a minimal safetensors writer (for `sdevo net forward` and the tests).
//!
//! The loaders take bytes; reading the file is the caller's business, so the pipeline crate never
//! touches the file system.

use std::collections::BTreeMap;

use super::WeightsError;

/// Element type of a tensor in its source file (everything is converted to f32 on load).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DType {
    /// IEEE binary32.
    F32,
    /// IEEE binary16.
    F16,
    /// bfloat16.
    BF16,
    /// IEEE binary64.
    F64,
}

impl DType {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::F32 => 4,
            DType::F16 | DType::BF16 => 2,
            DType::F64 => 8,
        }
    }

    /// The safetensors spelling (`F32`, `F16`, `BF16`, `F64`).
    pub fn name(self) -> &'static str {
        match self {
            DType::F32 => "F32",
            DType::F16 => "F16",
            DType::BF16 => "BF16",
            DType::F64 => "F64",
        }
    }

    fn from_safetensors(s: &str) -> Option<DType> {
        Some(match s {
            "F32" => DType::F32,
            "F16" => DType::F16,
            "BF16" => DType::BF16,
            "F64" => DType::F64,
            _ => return None,
        })
    }
}

/// Which container a state dict came from.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum SourceFormat {
    /// PyTorch zip + pickle (`torch.save`, torch ≥ 1.6), a bare state dict.
    PthStateDict,
    /// PyTorch zip + pickle, the `model_state_dict` entry of a training checkpoint.
    PthCheckpoint,
    /// safetensors.
    Safetensors,
}

impl SourceFormat {
    /// Short human name.
    pub fn name(self) -> &'static str {
        match self {
            SourceFormat::PthStateDict => "pytorch-zip state dict",
            SourceFormat::PthCheckpoint => "pytorch-zip checkpoint (model_state_dict)",
            SourceFormat::Safetensors => "safetensors",
        }
    }
}

/// One tensor, converted to f32, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Shape, outermost first.
    pub shape: Vec<usize>,
    /// Element type in the source file.
    pub dtype: DType,
    /// Values, row-major.
    pub data: Vec<f32>,
}

impl Tensor {
    /// An f32 tensor; `data.len()` must equal the product of `shape`.
    pub fn f32(shape: Vec<usize>, data: Vec<f32>) -> Tensor {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        Tensor {
            shape,
            dtype: DType::F32,
            data,
        }
    }
}

/// Named tensors.
#[derive(Clone, Debug)]
pub struct StateDict {
    /// Tensors by key.
    pub tensors: BTreeMap<String, Tensor>,
    /// The container they came from.
    pub format: SourceFormat,
}

impl StateDict {
    /// Reads a `.pth` (zip) or safetensors file from its bytes, chosen by the first bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<StateDict, WeightsError> {
        if bytes.starts_with(b"PK\x03\x04") || bytes.starts_with(b"PK\x05\x06") {
            super::pth::read_pth(bytes)
        } else if bytes.len() >= 2 && bytes[0] == 0x80 && bytes[1] <= 5 {
            Err(WeightsError::LegacyPickle)
        } else {
            read_safetensors(bytes)
        }
    }

    /// Random weights with every key and shape of network.md §8.2 for the given sizes, for
    /// benchmarks and allocation tests (not a trained network). Weights are uniform in
    /// `±sqrt(3 / fan_in)` (unit-variance outputs), biases in `±0.1`, LayerNorm scales near 1;
    /// deterministic for a seed.
    pub fn random(dims: super::NetDims, seed: u64) -> StateDict {
        let mut rng = super::SplitMix64(seed);
        let mut tensors = BTreeMap::new();
        let mut add = |key: String, shape: Vec<usize>| {
            let n: usize = shape.iter().product();
            let fan_in: usize = shape.iter().skip(1).product::<usize>().max(1);
            let is_ln = key.contains("norm")
                || key.contains("gru.0")
                || key.contains("gru.2")
                || key.contains("corr.3");
            let data = (0..n)
                .map(|_| {
                    let u = super::Uniforms::next_uniform(&mut rng) as f32 * 2.0 - 1.0;
                    if shape.len() == 1 && is_ln && key.ends_with("weight") {
                        1.0 + 0.1 * u
                    } else if shape.len() == 1 {
                        0.1 * u
                    } else {
                        u * (3.0 / fan_in as f32).sqrt()
                    }
                })
                .collect();
            tensors.insert(key, Tensor::f32(shape, data));
        };
        let super::NetDims {
            bins,
            dim,
            dim_fnet,
            dim_inet,
            corr_dim,
        } = dims;
        for (enc, out) in [("fnet", dim_fnet), ("inet", dim_inet)] {
            let p = format!("patchify.{enc}");
            let mut conv = |name: String, o: usize, i: usize, k: usize| {
                add(format!("{name}.weight"), vec![o, i, k, k]);
                add(format!("{name}.bias"), vec![o]);
            };
            conv(format!("{p}.conv1"), dim, bins, 7);
            for b in 0..2 {
                conv(format!("{p}.layer1.{b}.conv1"), dim, dim, 3);
                conv(format!("{p}.layer1.{b}.conv2"), dim, dim, 3);
            }
            conv(format!("{p}.layer2.0.conv1"), 2 * dim, dim, 3);
            conv(format!("{p}.layer2.0.conv2"), 2 * dim, 2 * dim, 3);
            conv(format!("{p}.layer2.0.downsample.0"), 2 * dim, dim, 1);
            conv(format!("{p}.layer2.1.conv1"), 2 * dim, 2 * dim, 3);
            conv(format!("{p}.layer2.1.conv2"), 2 * dim, 2 * dim, 3);
            conv(format!("{p}.conv2"), out, 2 * dim, 1);
        }
        for (i, (o, c)) in [(8, bins), (16, 8), (32, 16), (1, 32)]
            .into_iter()
            .enumerate()
        {
            add(
                format!("patchify.scorer.scorer.{}.weight", 2 * i),
                vec![o, c, 3, 3],
            );
            add(format!("patchify.scorer.scorer.{}.bias", 2 * i), vec![o]);
        }
        let d = dim_inet;
        let mut lin = |k: &str, o: usize, i: usize| {
            add(format!("update.{k}.weight"), vec![o, i]);
            add(format!("update.{k}.bias"), vec![o]);
        };
        lin("corr.0", d, corr_dim);
        for k in ["corr.2", "corr.5", "c1.0", "c1.2", "c2.0", "c2.2"] {
            lin(k, d, d);
        }
        for a in ["agg_kk", "agg_ij"] {
            for f in ["f", "g", "h"] {
                lin(&format!("{a}.{f}"), d, d);
            }
        }
        for g in ["gru.1", "gru.3"] {
            for f in ["gate.0", "res.0", "res.2"] {
                lin(&format!("{g}.{f}"), d, d);
            }
        }
        lin("d.1", 2, d);
        lin("w.1", 2, d);
        for k in ["norm", "corr.3", "gru.0", "gru.2"] {
            add(format!("update.{k}.weight"), vec![d]);
            add(format!("update.{k}.bias"), vec![d]);
        }
        StateDict {
            tensors,
            format: SourceFormat::Safetensors,
        }
    }

    /// The dtypes present, for reporting.
    pub fn dtypes(&self) -> Vec<DType> {
        let mut d: Vec<DType> = self.tensors.values().map(|t| t.dtype).collect();
        d.sort();
        d.dedup();
        d
    }
}

/// Converts raw little-endian bytes of `dtype` to f32.
pub(crate) fn decode_le(bytes: &[u8], dtype: DType, out: &mut Vec<f32>) {
    out.clear();
    out.reserve(bytes.len() / dtype.size());
    match dtype {
        DType::F32 => out.extend(
            bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        ),
        DType::F64 => {
            out.extend(bytes.chunks_exact(8).map(|b| {
                f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32
            }))
        }
        DType::F16 => out.extend(
            bytes
                .chunks_exact(2)
                .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]]))),
        ),
        DType::BF16 => out.extend(
            bytes
                .chunks_exact(2)
                .map(|b| f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16)),
        ),
    }
}

/// IEEE binary16 → binary32 (exact; subnormals, infinities and NaN included).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let man = (h & 0x3ff) as u32;
    let bits = match exp {
        0 if man == 0 => sign,
        0 => {
            // Subnormal: value = man · 2⁻²⁴.
            let v = man as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        0x1f => sign | 0x7f80_0000 | (man << 13),
        _ => sign | ((exp + 112) << 23) | (man << 13),
    };
    f32::from_bits(bits)
}

/// `x` rounded to the nearest binary16 (ties to even), as bits; overflow gives ±∞, NaN stays NaN.
pub fn f32_to_f16(x: f32) -> u16 {
    let b = x.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let exp = ((b >> 23) & 0xff) as i32;
    let man = b & 0x007f_ffff;
    if exp == 0xff {
        // ∞ or NaN (keep a quiet NaN bit).
        return sign | 0x7c00 | if man != 0 { 0x0200 } else { 0 };
    }
    let e = exp - 127 + 15;
    if e >= 0x1f {
        return sign | 0x7c00;
    }
    if e <= 0 {
        // Subnormal binary16 (or zero): the value is m · 2^-24 with the implicit bit restored.
        if e < -10 {
            return sign;
        }
        let m = man | 0x0080_0000;
        let shift = (14 - e) as u32;
        let half = m >> shift;
        let rest = m & ((1 << shift) - 1);
        let mid = 1 << (shift - 1);
        let round = rest > mid || (rest == mid && (half & 1) == 1);
        return sign | (half + round as u32) as u16;
    }
    let half = ((e as u32) << 10) | (man >> 13);
    let rest = man & 0x1fff;
    let round = rest > 0x1000 || (rest == 0x1000 && (half & 1) == 1);
    // A carry out of the mantissa bumps the exponent (up to ∞), as it should.
    sign | (half + round as u32) as u16
}

/// Parses a safetensors file (8-byte little-endian header length, JSON header, data).
pub fn read_safetensors(bytes: &[u8]) -> Result<StateDict, WeightsError> {
    let bad = |why: String| WeightsError::BadSafetensors { why };
    if bytes.len() < 8 {
        return Err(bad(format!(
            "file is {} bytes, shorter than the 8-byte header length",
            bytes.len()
        )));
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let header = bytes.get(8..8usize.saturating_add(n)).ok_or_else(|| {
        bad(format!(
            "header of {n} bytes runs past the end of a {}-byte file",
            bytes.len()
        ))
    })?;
    let data = &bytes[8 + n..];
    let json: serde_json::Value =
        serde_json::from_slice(header).map_err(|e| bad(format!("header is not JSON: {e}")))?;
    let obj = json
        .as_object()
        .ok_or_else(|| bad("header is not a JSON object".into()))?;
    let mut tensors = BTreeMap::new();
    let mut buf = Vec::new();
    for (name, v) in obj {
        if name == "__metadata__" {
            continue;
        }
        let dt = v.get("dtype").and_then(|d| d.as_str()).unwrap_or("");
        let dtype = DType::from_safetensors(dt).ok_or_else(|| WeightsError::UnsupportedDtype {
            key: name.clone(),
            dtype: dt.to_string(),
        })?;
        let shape: Vec<usize> = v
            .get("shape")
            .and_then(|s| s.as_array())
            .ok_or_else(|| bad(format!("{name}: no shape")))?
            .iter()
            .map(|d| d.as_u64().map(|d| d as usize))
            .collect::<Option<_>>()
            .ok_or_else(|| bad(format!("{name}: shape is not a list of integers")))?;
        let offs = v
            .get("data_offsets")
            .and_then(|s| s.as_array())
            .filter(|a| a.len() == 2)
            .and_then(|a| Some((a[0].as_u64()? as usize, a[1].as_u64()? as usize)))
            .ok_or_else(|| bad(format!("{name}: no data_offsets [begin, end]")))?;
        let numel: usize = shape.iter().product();
        if offs.1 < offs.0 || offs.1 - offs.0 != numel * dtype.size() {
            return Err(bad(format!(
                "{name}: data_offsets {:?} hold {} bytes, shape {shape:?} of {} needs {}",
                offs,
                offs.1.saturating_sub(offs.0),
                dtype.name(),
                numel * dtype.size()
            )));
        }
        let raw = data
            .get(offs.0..offs.1)
            .ok_or_else(|| WeightsError::Truncated {
                key: name.clone(),
                need: offs.1,
                have: data.len(),
            })?;
        decode_le(raw, dtype, &mut buf);
        tensors.insert(
            name.clone(),
            Tensor {
                shape,
                dtype,
                data: buf.clone(),
            },
        );
    }
    Ok(StateDict {
        tensors,
        format: SourceFormat::Safetensors,
    })
}

/// Writes f32 tensors as a safetensors file (keys sorted; no metadata).
pub fn write_safetensors<'a>(
    tensors: impl IntoIterator<Item = (&'a str, &'a [usize], &'a [f32])>,
) -> Vec<u8> {
    let mut items: Vec<_> = tensors.into_iter().collect();
    items.sort_by(|a, b| a.0.cmp(b.0));
    let mut header = serde_json::Map::new();
    let mut off = 0usize;
    for (name, shape, data) in &items {
        let len = data.len() * 4;
        header.insert(
            name.to_string(),
            serde_json::json!({ "dtype": "F32", "shape": shape, "data_offsets": [off, off + len] }),
        );
        off += len;
    }
    let mut h =
        serde_json::to_vec(&serde_json::Value::Object(header)).expect("a JSON map serialises");
    // Pad the header with spaces so the data starts 8-byte aligned (allowed by the format).
    while !(h.len() + 8).is_multiple_of(8) {
        h.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + h.len() + off);
    out.extend_from_slice(&(h.len() as u64).to_le_bytes());
    out.extend_from_slice(&h);
    for (_, _, data) in &items {
        for v in data.iter() {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_conversion_is_exact_on_known_values() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x0001), 5.960_464_5e-8);
        assert_eq!(f16_to_f32(0x7c00), f32::INFINITY);
        assert!(f16_to_f32(0x7e00).is_nan());
        assert_eq!(f16_to_f32(0x8000).to_bits(), (-0.0f32).to_bits());
    }

    #[test]
    fn safetensors_round_trip_and_truncation() {
        let a = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b = [7.0f32];
        let bytes = write_safetensors([
            ("a", &[2usize, 3][..], &a[..]),
            ("b", &[1usize][..], &b[..]),
        ]);
        let sd = StateDict::from_bytes(&bytes).unwrap();
        assert_eq!(sd.format, SourceFormat::Safetensors);
        assert_eq!(sd.tensors["a"].shape, vec![2, 3]);
        assert_eq!(sd.tensors["a"].data, a);
        assert_eq!(sd.tensors["b"].data, b);
        let err = StateDict::from_bytes(&bytes[..bytes.len() - 2]).unwrap_err();
        assert!(
            matches!(err, WeightsError::Truncated { ref key, .. } if key == "b"),
            "{err}"
        );
        let err = StateDict::from_bytes(&bytes[..20]).unwrap_err();
        assert!(matches!(err, WeightsError::BadSafetensors { .. }), "{err}");
    }

    #[test]
    fn every_binary16_round_trips() {
        for h in 0..=u16::MAX {
            let x = f16_to_f32(h);
            if x.is_nan() {
                assert!(f16_to_f32(f32_to_f16(x)).is_nan(), "{h:#06x}");
            } else {
                assert_eq!(f32_to_f16(x), h, "{h:#06x} → {x}");
            }
        }
    }

    #[test]
    fn rounding_is_to_nearest_even() {
        // Known values: 1 + 2^-11 is a tie between 1 and 1 + 2^-10 → 1 (even).
        assert_eq!(f32_to_f16(1.0 + 2f32.powi(-11)), 0x3c00);
        assert_eq!(f32_to_f16(1.0 + 3.0 * 2f32.powi(-11)), 0x3c02);
        assert_eq!(f32_to_f16(65504.0), 0x7bff);
        assert_eq!(f32_to_f16(65520.0), 0x7c00, "rounds to ∞");
        assert_eq!(f32_to_f16(-0.0), 0x8000);
        assert_eq!(f32_to_f16(2f32.powi(-24)), 0x0001);
        assert_eq!(f32_to_f16(2f32.powi(-26)), 0x0000);
        assert_eq!(f32_to_f16(0.1), 0x2e66);
        // Relative error of nearest rounding: at most 2^-11 for normal values.
        let mut x = 1e-4f32;
        while x < 6e4 {
            let r = f16_to_f32(f32_to_f16(x));
            assert!(((r - x) / x).abs() <= 2f32.powi(-11) * 1.0001, "{x} → {r}");
            x *= 1.013;
        }
    }
}
