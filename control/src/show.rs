//! Numbers in messages for people: short whatever their size, so that a reason is never cut
//! off by a 1e300 spelled out in 301 digits.

/// `x` as `{}` while that is short (|x| in [1e-4, 1e6), or 0), else as `{:e}`.
pub fn short(x: f64) -> String {
    let a = x.abs();
    if a == 0.0 || !a.is_finite() || (1e-4..1e6).contains(&a) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

#[cfg(test)]
mod tests {
    use super::short;

    #[test]
    fn large_and_small_numbers_are_short() {
        assert_eq!(short(1e300), "1e300");
        assert_eq!(short(-2.5e-9), "-2.5e-9");
        assert_eq!(short(40.0), "40");
        assert_eq!(short(0.02), "0.02");
        assert_eq!(short(f64::NAN), "NaN");
        assert_eq!(short(0.0), "0");
    }
}
