//! The PyTorch parity fixtures of `tests/data/net` (written by training/make_fixtures.py) and
//! the relative-error check, shared by the CPU (`pipeline/tests/parity.rs`) and GPU
//! (`pipeline/gpu/tests/parity.rs`) parity tests; included with `#[path = …] mod net_fixtures;`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use pipeline::net::{CorrEdge, StateDict, Tensor};

/// `tests/data/net/NAME` of the workspace (found upwards from the crate being tested).
pub fn data(name: &str) -> Vec<u8> {
    let start = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = start
        .ancestors()
        .map(|a| a.join("tests/data/net"))
        .find(|d| d.is_dir())
        .unwrap_or_else(|| PathBuf::from("tests/data/net"));
    let p = dir.join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("fixture {}: {e}", p.display()))
}

/// The tensors of a safetensors fixture by name.
pub fn io(name: &str) -> BTreeMap<String, Tensor> {
    StateDict::from_bytes(&data(name))
        .expect("fixture parses")
        .tensors
}

/// `max|a − b| / max|b|`, asserting it is within `tol`; returns it for the report.
pub fn check_rel(label: &str, what: &str, a: &[f32], b: &[f32], tol: f64) -> f64 {
    assert_eq!(a.len(), b.len(), "{what}: length");
    let scale = b
        .iter()
        .fold(0.0f64, |m, &v| m.max(v.abs() as f64))
        .max(1e-30);
    let err = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (&x, &y)| m.max((x as f64 - y as f64).abs()));
    let rel = err / scale;
    eprintln!("{label} {what}: max abs err {err:.3e}, scale {scale:.3e}, relative {rel:.3e}");
    assert!(rel <= tol, "{what}: relative error {rel:.3e} > {tol:e}");
    rel
}

/// The correlation edges of a fixture: patch `kk[e]` against frame `jj[e]`.
#[allow(dead_code)] // not every test that includes this file correlates
pub fn corr_edges(t: &BTreeMap<String, Tensor>) -> Vec<CorrEdge> {
    t["kk"]
        .data
        .iter()
        .zip(&t["jj"].data)
        .map(|(&k, &j)| CorrEdge {
            patch: k as usize,
            frame: j as usize,
        })
        .collect()
}
