//! Bundle adjustment at the DSEC configuration (tracker.md §4.2, §6.4: 11 live frames, 96 patches
//! per frame, r = RW = OW = 10, so 15,744 temporal edges, 1,056 stereo edges and a 10-pose window):
//! one tracker BA call (2 Gauss–Newton iterations, §8 step 8) on one core. Peer in the same run:
//! one dense Cholesky factorisation (faer, one thread) of the full, non-Schur normal equations of
//! the same problem (60 pose + 1,056 depth unknowns).
//!
//! Before timing, the binary checks that a steady-state call does not allocate (a counting global
//! allocator; this bench is its own binary) and panics if it does.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
use pipeline::track::synthetic::{SyntheticConfig, SyntheticProblem};
use pipeline::track::{BaConfig, BaOutcome, BundleAdjuster};

#[path = "../../tests/common/counting_alloc.rs"]
mod counting_alloc;

#[global_allocator]
static GLOBAL: counting_alloc::Counting = counting_alloc::Counting;

fn ba(c: &mut Criterion) {
    let p = SyntheticProblem::generate(&SyntheticConfig {
        pixel_noise_px: 0.5,
        ..SyntheticConfig::dsec(2026)
    });
    let problem = p.problem();
    let (poses0, patches0) = p.perturbed_state(7, 0.03, 0.01, 0.2);
    let (mut poses, mut patches) = (poses0.clone(), patches0.clone());
    let mut solver = BundleAdjuster::new(BaConfig::default());

    // Warm-up sizes the scratch; after it a call must not touch the heap.
    for _ in 0..2 {
        solver.solve(&problem, &mut poses, &mut patches).unwrap();
    }
    let before = counting_alloc::allocations();
    for _ in 0..5 {
        poses.copy_from_slice(&poses0);
        patches.copy_from_slice(&patches0);
        let report = solver.solve(&problem, &mut poses, &mut patches).unwrap();
        assert_eq!(report.outcome, BaOutcome::Solved);
    }
    assert_eq!(
        counting_alloc::allocations(),
        before,
        "a steady-state BA call allocated"
    );

    let mut g = c.benchmark_group("ba_dsec");
    g.bench_function("schur_2_iterations", |b| {
        b.iter(|| {
            poses.copy_from_slice(&poses0);
            patches.copy_from_slice(&patches0);
            black_box(solver.solve(&problem, &mut poses, &mut patches).unwrap())
        })
    });
    g.bench_function("reset_state_only", |b| {
        b.iter(|| {
            poses.copy_from_slice(&poses0);
            patches.copy_from_slice(&patches0);
            black_box((&poses, &patches));
        })
    });

    // Peer: the full system without the Schur complement. The values only need to be SPD; the
    // cost of a dense factorisation does not depend on them.
    let dim = 6 * problem.optimised_poses.len() + p.stereo.len();
    let spd = faer::Mat::<f64>::from_fn(dim, dim, |i, j| {
        if i == j {
            dim as f64
        } else {
            1.0 / (1.0 + (i as f64 - j as f64).abs())
        }
    });
    let mut work = spd.clone();
    let mut mem = MemBuffer::new(cholesky_in_place_scratch::<f64>(
        dim,
        faer::Par::Seq,
        Default::default(),
    ));
    g.bench_function("peer_dense_cholesky_full_system", |b| {
        b.iter(|| {
            work.copy_from(&spd);
            let stack = MemStack::new(&mut mem);
            cholesky_in_place(
                work.as_mut(),
                Default::default(),
                faer::Par::Seq,
                stack,
                Default::default(),
            )
            .unwrap();
            black_box(&work);
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    targets = ba
}
criterion_main!(benches);
