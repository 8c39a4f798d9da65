//! Reads every event of one camera's HDF5 file and prints the rate, for the bench script
//! `training/bench_datasets.py` (which times h5py on the same file in the same run).
//!
//!     cargo run --release -p datasets --example read_rate -- FILE.h5 [REPEATS]
//!
//! The file must be in the DSEC layout (`events/{x,y,t,p}`, `ms_to_idx`, `t_offset`).

use std::path::PathBuf;
use std::time::Instant;

use datasets::{CHUNK_EVENTS, Dataset, H5EventReader, H5Layout};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = PathBuf::from(args.next().ok_or("usage: read_rate FILE.h5 [REPEATS]")?);
    let repeats: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(3);
    let mut best = f64::INFINITY;
    let mut n_events = 0u64;
    let mut checksum = 0i64;
    // One buffer for the whole run: the reader's own column buffers are reused too.
    let mut buf = Vec::with_capacity(CHUNK_EVENTS as usize);
    for _ in 0..repeats.max(1) {
        let t0 = Instant::now();
        let mut r = H5EventReader::open(&path, Dataset::Dsec, &H5Layout::dsec(), 640, 480)?;
        let (mut n, mut sum) = (0u64, 0i64);
        loop {
            buf.clear();
            if r.read_into(&mut buf, CHUNK_EVENTS as usize)? == 0 {
                break;
            }
            n += buf.len() as u64;
            for e in &buf {
                sum = sum.wrapping_add(
                    e.t ^ (e.x as i64) ^ ((e.y as i64) << 16) ^ e.polarity.bit() as i64,
                );
            }
        }
        best = best.min(t0.elapsed().as_secs_f64());
        n_events = n;
        checksum = sum;
    }
    // Peak resident memory of this process (Linux), to show it does not grow with the file.
    let hwm_kib: u64 = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0);
    println!(
        "{{\"events\": {n_events}, \"best_s\": {best:.6}, \"events_per_s\": {:.1}, \"checksum\": {checksum}, \"peak_rss_kib\": {hwm_kib}}}",
        n_events as f64 / best
    );
    Ok(())
}
