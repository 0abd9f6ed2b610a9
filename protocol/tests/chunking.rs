//! Chunk splitting and bounded reassembly.
#![allow(clippy::unwrap_used)] // helpers outside #[test] fns

use proptest::prelude::*;
use protocol::*;
use std::time::{Duration, Instant};

fn payload(len: usize, salt: u8) -> Vec<u8> {
    (0..len)
        .map(|i| (i as u8).wrapping_mul(31).wrapping_add(salt))
        .collect()
}

fn limits() -> ReassemblerLimits {
    ReassemblerLimits {
        max_in_flight: 4,
        max_total_bytes: 1 << 20,
        max_message_bytes: 1 << 20,
        stale_after: Duration::from_secs(5),
    }
}

/// Feeds chunks through their envelope, as the wire does.
fn feed(
    r: &mut Reassembler<u8>,
    source: u8,
    chunk: &Chunk,
    now: Instant,
) -> Result<ChunkOutcome, ChunkError> {
    let wire: Chunk = decode(&encode(chunk).unwrap()).unwrap();
    r.accept(source, wire, now)
}

#[test]
fn split_covers_the_payload_exactly() {
    let data = payload(10_001, 1);
    let chunks = split(Seq(9), &data, 1000).unwrap();
    assert_eq!(chunks.len(), 11);
    assert!(
        chunks
            .iter()
            .all(|c| c.count == 11 && c.total_len == 10_001 && c.stream_seq == Seq(9))
    );
    assert_eq!(
        chunks
            .iter()
            .flat_map(|c| c.bytes.clone())
            .collect::<Vec<_>>(),
        data
    );
    assert_eq!(split(Seq(1), &[], 1000).unwrap().len(), 1);
    assert!(
        split(
            Seq(1),
            &vec![0; (chunk::MAX_CHUNKED_PAYLOAD_BYTES + 1) as usize],
            1 << 20
        )
        .is_err()
    );
}

#[test]
fn single_chunk_completes_at_once() {
    let mut r = Reassembler::new(limits());
    let chunk = split(Seq(1), &payload(100, 0), 1000).unwrap().remove(0);
    assert_eq!(
        feed(&mut r, 0, &chunk, Instant::now()),
        Ok(ChunkOutcome::Complete(payload(100, 0)))
    );
    assert_eq!(r.in_flight(), 0);
}

#[test]
fn interleaved_sources_do_not_mix() {
    let now = Instant::now();
    let mut r = Reassembler::new(limits());
    let a = split(Seq(5), &payload(3000, 1), 1000).unwrap();
    let b = split(Seq(5), &payload(3000, 2), 1000).unwrap();
    let mut done = Vec::new();
    for (ca, cb) in a.iter().zip(&b) {
        for (source, c) in [(1, ca), (2, cb)] {
            if let ChunkOutcome::Complete(p) = feed(&mut r, source, c, now).unwrap() {
                done.push((source, p));
            }
        }
    }
    assert_eq!(done, vec![(1, payload(3000, 1)), (2, payload(3000, 2))]);
    assert_eq!(r.buffered_bytes(), 0);
}

#[test]
fn inconsistent_chunks_are_rejected() {
    let now = Instant::now();
    let mut r = Reassembler::new(limits());
    let chunks = split(Seq(1), &payload(3000, 0), 1000).unwrap();
    assert_eq!(feed(&mut r, 0, &chunks[0], now), Ok(ChunkOutcome::Pending));
    let mut other_count = chunks[1].clone();
    other_count.count = 4;
    other_count.total_len = 4000;
    assert!(matches!(
        feed(&mut r, 0, &other_count, now),
        Err(ChunkError::Inconsistent { .. })
    ));
    assert_eq!(r.in_flight(), 0);

    assert_eq!(feed(&mut r, 0, &chunks[0], now), Ok(ChunkOutcome::Pending));
    let mut changed = chunks[0].clone();
    changed.bytes[0] ^= 1;
    assert!(matches!(
        feed(&mut r, 0, &changed, now),
        Err(ChunkError::Inconsistent { .. })
    ));

    // Pieces that add up to more than the declared total.
    let mut long = chunks.clone();
    long[2].bytes = vec![0; 1000];
    long[1].bytes = vec![0; 1000];
    long[0].bytes = vec![0; 1001];
    let results: Vec<_> = long.iter().map(|c| r.accept(0, c.clone(), now)).collect();
    assert!(
        results
            .iter()
            .any(|res| matches!(res, Err(ChunkError::Inconsistent { .. })))
    );
    assert_eq!(r.buffered_bytes(), 0);
}

#[test]
fn stale_partials_are_dropped() {
    let start = Instant::now();
    let mut r = Reassembler::new(limits());
    let chunks = split(Seq(1), &payload(3000, 0), 1000).unwrap();
    feed(&mut r, 0, &chunks[0], start).unwrap();
    let late = start + Duration::from_secs(6);
    assert_eq!(feed(&mut r, 0, &chunks[1], late), Ok(ChunkOutcome::Pending));
    assert_eq!(r.dropped_partials(), 1);
    // The first chunk was dropped with the stale partial, so the message needs it again.
    assert_eq!(feed(&mut r, 0, &chunks[2], late), Ok(ChunkOutcome::Pending));
    assert_eq!(
        feed(&mut r, 0, &chunks[0], late),
        Ok(ChunkOutcome::Complete(payload(3000, 0)))
    );
}

#[test]
fn memory_stays_bounded() {
    let now = Instant::now();
    let mut r = Reassembler::new(ReassemblerLimits {
        max_total_bytes: 10_000,
        max_message_bytes: 10_000,
        ..limits()
    });
    // Many partial messages: only max_in_flight are kept, oldest evicted first.
    for seq in 0..10u64 {
        let chunks = split(Seq(seq), &payload(2000, 0), 1000).unwrap();
        feed(&mut r, 0, &chunks[0], now + Duration::from_millis(seq)).unwrap();
        assert!(r.in_flight() <= 4);
        assert!(r.buffered_bytes() <= 10_000);
    }
    assert_eq!(r.dropped_partials(), 6);
    // A message over the per-message bound is refused outright.
    let big = split(Seq(99), &payload(20_000, 0), 1000).unwrap();
    assert!(matches!(
        feed(&mut r, 0, &big[0], now),
        Err(ChunkError::TooLarge { .. })
    ));
    // A message filling the byte budget evicts the others and completes.
    let full = split(Seq(100), &payload(10_000, 3), 1000).unwrap();
    let last = full
        .iter()
        .map(|c| feed(&mut r, 0, c, now + Duration::from_secs(1)).unwrap())
        .last();
    assert_eq!(last, Some(ChunkOutcome::Complete(payload(10_000, 3))));
    assert_eq!(r.in_flight(), 0);
}

proptest! {
    #[test]
    fn shuffled_and_duplicated_chunks_reassemble(
        len in 0usize..20_000,
        max_chunk in 1usize..3000,
        order in any::<u64>(),
        duplicate_every in 1usize..5,
    ) {
        let data = payload(len, (order % 251) as u8);
        let chunks = split(Seq(order), &data, max_chunk.max(len / 1000 + 1)).unwrap();
        let mut sequence: Vec<Chunk> = chunks.iter().cloned().chain(chunks.iter().step_by(duplicate_every).cloned()).collect();
        // Deterministic shuffle from the generated seed.
        let mut state = order | 1;
        for i in (1..sequence.len()).rev() {
            state ^= state << 13; state ^= state >> 7; state ^= state << 17;
            sequence.swap(i, (state % (i as u64 + 1)) as usize);
        }
        let now = Instant::now();
        let mut r = Reassembler::new(ReassemblerLimits::default());
        let mut completed = Vec::new();
        for c in &sequence {
            match feed(&mut r, 0, c, now).unwrap() {
                ChunkOutcome::Complete(p) => completed.push(p),
                ChunkOutcome::Pending | ChunkOutcome::Duplicate => {}
            }
        }
        // Duplicates arriving after completion start a new partial, which never
        // completes unless every chunk comes again; the first completion is the payload.
        prop_assert!(!completed.is_empty());
        prop_assert_eq!(&completed[0], &data);
        prop_assert!(completed.iter().all(|p| p == &data));
    }

    #[test]
    fn random_chunks_never_panic(
        seqs in prop::collection::vec((0u64..4, 0u32..8, 1u32..8, 0u32..64, prop::collection::vec(any::<u8>(), 0..64)), 0..200)
    ) {
        let mut r = Reassembler::new(ReassemblerLimits { max_in_flight: 3, max_total_bytes: 256, max_message_bytes: 128, stale_after: Duration::from_secs(1) });
        let now = Instant::now();
        for (i, (seq, index, count, total_len, bytes)) in seqs.into_iter().enumerate() {
            let chunk = Chunk { stream_seq: Seq(seq), index, count, total_len, bytes };
            if chunk.validate().is_err() { continue; }
            if let Ok(ChunkOutcome::Complete(p)) = r.accept(0, chunk.clone(), now + Duration::from_millis(i as u64 * 10)) {
                prop_assert_eq!(p.len(), total_len as usize);
            }
            prop_assert!(r.buffered_bytes() <= 256);
            prop_assert!(r.in_flight() <= 3);
        }
    }
}
