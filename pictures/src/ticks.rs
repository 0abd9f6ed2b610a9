//! Axis ticks at "nice" numbers (1, 2 or 5 times a power of ten) and their labels.

/// Evenly spaced ticks at a nice step covering `[lo, hi]`, about `target` of them: the
/// first tick is at or below `lo`, the last at or above `hi`. A degenerate or non-finite
/// interval gives an empty list.
pub(crate) fn nice_ticks(lo: f64, hi: f64, target: u32) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Vec::new();
    }
    let step = nice_step((hi - lo) / f64::from(target.max(1)));
    let first = (lo / step).floor() as i64;
    let last = (hi / step).ceil() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// The smallest value of the form {1, 2, 5} x 10^k that is at least `raw` (> 0).
fn nice_step(raw: f64) -> f64 {
    let power = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * power)
        .find(|&step| step >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * power)
}

/// Formats `value` with just enough decimals for ticks `step` apart.
pub(crate) fn tick_label(value: f64, step: f64) -> String {
    let decimals = if step > 0.0 && step.is_finite() {
        (-step.log10().floor()).max(0.0) as usize
    } else {
        2
    };
    // Avoid "-0" for a tick that is zero up to rounding.
    let value = if value.abs() < step.abs() * 1e-6 {
        0.0
    } else {
        value
    };
    format!("{value:.decimals$}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn is_nice(step: f64) -> bool {
        let mantissa = step / 10f64.powf(step.log10().floor());
        [1.0, 2.0, 5.0].iter().any(|m| (mantissa - m).abs() < 1e-6)
    }

    #[test]
    fn ticks_cover_the_interval_at_a_nice_step() {
        for (lo, hi) in [
            (0.0, 200.0),
            (-3.7, 12.2),
            (0.001, 0.0042),
            (4.0, 25.0),
            (1e6, 1e6 + 3.0),
        ] {
            let ticks = nice_ticks(lo, hi, 6);
            assert!(ticks.len() >= 2, "{lo}..{hi}: {ticks:?}");
            let first = ticks[0];
            let last = ticks[ticks.len() - 1];
            assert!(first <= lo && last >= hi, "{lo}..{hi}: {ticks:?}");
            let step = ticks[1] - ticks[0];
            assert!(is_nice(step), "step {step}");
            assert!(ticks.len() <= 14, "{lo}..{hi}: {} ticks", ticks.len());
            // The interval is not padded by more than one step each side.
            assert!(lo - first < step + 1e-9 && last - hi < step + 1e-9);
        }
    }

    #[test]
    fn known_interval_gets_the_expected_ticks() {
        assert_eq!(
            nice_ticks(0.0, 200.0, 5),
            vec![0.0, 50.0, 100.0, 150.0, 200.0]
        );
    }

    #[test]
    fn degenerate_intervals_give_no_ticks() {
        assert!(nice_ticks(1.0, 1.0, 5).is_empty());
        assert!(nice_ticks(2.0, 1.0, 5).is_empty());
        assert!(nice_ticks(f64::NAN, 1.0, 5).is_empty());
        assert!(nice_ticks(0.0, f64::INFINITY, 5).is_empty());
    }

    #[test]
    fn labels_carry_as_many_decimals_as_the_step_needs() {
        assert_eq!(tick_label(150.0, 50.0), "150");
        assert_eq!(tick_label(0.25, 0.05), "0.25");
        assert_eq!(tick_label(1.5, 0.5), "1.5");
        assert_eq!(tick_label(-1e-17, 0.1), "0.0");
    }
}
