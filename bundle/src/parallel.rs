//! Work split over scoped threads: contiguous ranges of points, balanced by their
//! observation counts, each on its own thread (the first on the caller's).
//!
//! `std::thread::scope` rather than rayon: every parallel phase of an LM iteration is
//! one fork-join over a handful of large, equal chunks, so a work-stealing pool would buy
//! nothing over a spawn per chunk (tens of microseconds against tens of milliseconds of
//! work) and would add a dependency and a global pool the mapping back end does not want.

use std::ops::Range;

/// Splits `0..n` (`n = prefix.len() - 1`) into at most `parts` contiguous ranges of
/// about equal weight, where item `i` weighs `prefix[i + 1] - prefix[i]`. Empty ranges
/// are dropped, so the result may be shorter than `parts` but is never empty.
pub(crate) fn balanced_ranges(prefix: &[usize], parts: usize) -> Vec<Range<usize>> {
    let n = prefix.len().saturating_sub(1);
    let total = prefix.last().copied().unwrap_or(0);
    let parts = parts.max(1);
    let mut ranges = Vec::with_capacity(parts);
    let mut start = 0;
    for p in 1..=parts {
        let end = if p == parts {
            n
        } else {
            let target = total * p / parts;
            // First item whose cumulative weight reaches the target.
            prefix[..=n]
                .partition_point(|&w| w < target)
                .clamp(start, n)
        };
        if end > start {
            ranges.push(start..end);
            start = end;
        }
    }
    if ranges.is_empty() {
        ranges.push(0..n);
    }
    ranges
}

/// Splits `slice` into consecutive pieces ending at the given offsets (increasing, the
/// last one at most `slice.len()`).
pub(crate) fn split_at_ends<T>(
    mut slice: &mut [T],
    ends: impl IntoIterator<Item = usize>,
) -> Vec<&mut [T]> {
    let mut pieces = Vec::new();
    let mut offset = 0;
    for end in ends {
        let (head, tail) = std::mem::take(&mut slice).split_at_mut(end - offset);
        pieces.push(head);
        slice = tail;
        offset = end;
    }
    pieces
}

/// Runs `f` on every job, each on its own scoped thread except the first, which runs on
/// the caller's; results come back in job order. A panicking job panics the caller.
pub(crate) fn run_each<J: Send, T: Send>(jobs: Vec<J>, f: impl Fn(J) -> T + Sync) -> Vec<T> {
    if jobs.len() <= 1 {
        return jobs.into_iter().map(f).collect();
    }
    let f = &f;
    std::thread::scope(|scope| {
        let mut jobs = jobs.into_iter();
        let first = jobs.next();
        let handles: Vec<_> = jobs.map(|job| scope.spawn(move || f(job))).collect();
        let mut results = Vec::with_capacity(handles.len() + 1);
        results.extend(first.map(f));
        for handle in handles {
            results.push(
                handle
                    .join()
                    .unwrap_or_else(|payload| std::panic::resume_unwind(payload)),
            );
        }
        results
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_cover_everything_once_and_balance_the_weight() {
        // Weights 5, 1, 1, 1, 1, 1 (prefix sums).
        let prefix = [0, 5, 6, 7, 8, 9, 10];
        for parts in 1..8 {
            let ranges = balanced_ranges(&prefix, parts);
            assert_eq!(ranges.first().map(|r| r.start), Some(0));
            assert_eq!(ranges.last().map(|r| r.end), Some(6));
            for pair in ranges.windows(2) {
                assert_eq!(pair[0].end, pair[1].start);
                assert!(pair[0].start < pair[0].end);
            }
            assert!(ranges.len() <= parts);
        }
        assert_eq!(balanced_ranges(&prefix, 2), vec![0..1, 1..6]);
        assert_eq!(balanced_ranges(&[0], 3), vec![0..0]);
    }

    #[test]
    fn jobs_run_in_order_on_disjoint_pieces() {
        let mut data: Vec<usize> = vec![0; 10];
        let pieces = split_at_ends(&mut data, [3, 3, 7, 10]);
        assert_eq!(
            pieces.iter().map(|p| p.len()).collect::<Vec<_>>(),
            [3, 0, 4, 3]
        );
        let sums = run_each(pieces.into_iter().enumerate().collect(), |(i, piece)| {
            piece.iter_mut().for_each(|x| *x = i);
            piece.len() * i
        });
        assert_eq!(sums, [0, 0, 8, 9]);
        assert_eq!(data, [0, 0, 0, 2, 2, 2, 2, 3, 3, 3]);
    }
}
