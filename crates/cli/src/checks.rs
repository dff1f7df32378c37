//! Checks of option values shared by the subcommands.

use anyhow::{Result, bail};

/// Fails on the first `(flag, value, min)` whose value is below its minimum, naming the flag:
/// `--batch 0: expected at least 1`.
pub fn at_least(counts: &[(&str, usize, usize)]) -> Result<()> {
    for &(flag, value, min) in counts {
        if value < min {
            bail!("{flag} {value}: expected at least {min}");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_value_below_its_minimum_is_named() {
        assert!(at_least(&[("--a", 1, 1), ("--b", 2, 2)]).is_ok());
        let e = at_least(&[("--a", 1, 1), ("--b", 1, 2), ("--c", 0, 1)]).unwrap_err();
        assert_eq!(e.to_string(), "--b 1: expected at least 2");
    }
}
