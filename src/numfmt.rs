//! Numbers in messages: a value a user typed (or a file held) is echoed readably, so
//! `1e300` is printed as `1e300`, not as 301 digits.

use std::fmt;

/// Display wrapper: the shortest exact decimal for ordinary magnitudes, scientific
/// notation for very large or very small ones, `NaN` / `inf` / `-inf` as such.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Num(pub f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let x = self.0;
        if x.is_nan() {
            return f.write_str("NaN");
        }
        if x.is_infinite() {
            return f.write_str(if x > 0.0 { "inf" } else { "-inf" });
        }
        let a = x.abs();
        if a != 0.0 && !(1e-4..1e9).contains(&a) {
            write!(f, "{x:e}")
        } else {
            write!(f, "{x}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Num;

    #[test]
    fn large_and_small_numbers_are_short() {
        assert_eq!(Num(1e300).to_string(), "1e300");
        assert_eq!(Num(-2.5e-7).to_string(), "-2.5e-7");
        assert_eq!(Num(550.0).to_string(), "550");
        assert_eq!(Num(0.02).to_string(), "0.02");
        assert_eq!(Num(0.0).to_string(), "0");
        assert_eq!(Num(f64::NAN).to_string(), "NaN");
        assert_eq!(Num(f64::NEG_INFINITY).to_string(), "-inf");
    }
}
