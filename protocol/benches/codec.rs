//! Codec throughput: the full `encode`/`decode` (envelope, lz4, validation) against bare
//! postcard on the same message, and chunk split + reassembly against two plain copies.
#![allow(clippy::unwrap_used)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use protocol::*;
use std::hint::black_box;
use std::time::{Duration, Instant};

fn depth_batch(points: usize) -> DepthBatch {
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % 100_000) as f32 * 1e-3
    };
    DepthBatch {
        robot: RobotId::new("drone1").unwrap(),
        seq: Seq(1),
        stamp_secs: 1.0,
        map_from_sensor: PoseWithCovariance::identity_with_diagonal([0.01; 6]),
        noise: NoiseParams {
            along: [0.01, 0.0, 0.001],
            lateral: [0.005, 0.0, 0.0],
        },
        max_height_m: Some(1.0),
        points_in_sensor: (0..points).map(|_| [next(), next(), next()]).collect(),
        flight_complete: false,
        anchor: None,
    }
}

/// Mean seconds per call of `f` over about `budget`.
fn time_per_call(budget: Duration, mut f: impl FnMut()) -> f64 {
    let start = Instant::now();
    let mut calls = 0u32;
    while start.elapsed() < budget || calls < 3 {
        f();
        calls += 1;
    }
    start.elapsed().as_secs_f64() / f64::from(calls)
}

fn codec(c: &mut Criterion) {
    let message = depth_batch(170_000); // ~2 MB, like a large depth batch
    let raw_len = postcard::to_allocvec(&message).unwrap().len() as u64;
    let encoded = encode(&message).unwrap();
    let mut group = c.benchmark_group("depth_batch_2mb");
    group.throughput(Throughput::Bytes(raw_len)).sample_size(20);
    group.bench_function("encode", |b| {
        b.iter(|| encode(black_box(&message)).unwrap())
    });
    group.bench_function("decode", |b| {
        b.iter(|| decode::<DepthBatch>(black_box(&encoded)).unwrap())
    });
    group.bench_function("postcard_reference_round_trip", |b| {
        b.iter(|| {
            let bytes = postcard::to_allocvec(black_box(&message)).unwrap();
            postcard::from_bytes::<DepthBatch>(&bytes).unwrap()
        })
    });
    group.finish();

    let budget = Duration::from_millis(700);
    let full = time_per_call(budget, || {
        black_box(decode::<DepthBatch>(&encode(&message).unwrap()).unwrap());
    });
    let reference = time_per_call(budget, || {
        let bytes = postcard::to_allocvec(&message).unwrap();
        black_box(postcard::from_bytes::<DepthBatch>(&bytes).unwrap());
    });
    let mb = raw_len as f64 / 1e6;
    println!(
        "codec round trip {:.1} MB/s (envelope+lz4+validation), bare postcard {:.1} MB/s, cost ratio {:.2}x; wire {} of {} bytes",
        mb / full,
        mb / reference,
        full / reference,
        encoded.len(),
        raw_len
    );
}

fn chunking(c: &mut Criterion) {
    let payload = encode(&depth_batch(170_000)).unwrap();
    let mut group = c.benchmark_group("chunk_2mb");
    group
        .throughput(Throughput::Bytes(payload.len() as u64))
        .sample_size(20);
    let round_trip = || {
        let mut reassembler = Reassembler::<()>::new(ReassemblerLimits::default());
        let now = Instant::now();
        let mut out = None;
        for chunk in split(Seq(1), &payload, 32 << 10).unwrap().into_iter().rev() {
            if let ChunkOutcome::Complete(p) = reassembler.accept((), chunk, now).unwrap() {
                out = Some(p);
            }
        }
        out.unwrap()
    };
    group.bench_function("split_reassemble_reversed", |b| b.iter(round_trip));
    // Reference: the two copies any split + reassembly must make, with no checks.
    let copy = || {
        let parts: Vec<Vec<u8>> = payload.chunks(32 << 10).map(<[u8]>::to_vec).collect();
        parts.concat()
    };
    group.bench_function("plain_copy_reference", |b| b.iter(copy));
    group.finish();
    let budget = Duration::from_millis(500);
    let ours = time_per_call(budget, || {
        black_box(round_trip());
    });
    let reference = time_per_call(budget, || {
        black_box(copy());
    });
    println!(
        "chunk split+reassemble {:.0} MB/s, plain copy {:.0} MB/s, cost ratio {:.2}x",
        payload.len() as f64 / 1e6 / ours,
        payload.len() as f64 / 1e6 / reference,
        ours / reference
    );
}

criterion_group!(benches, codec, chunking);
criterion_main!(benches);
