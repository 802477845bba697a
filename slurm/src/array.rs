//! Splitting a large worker array over several sbatch submissions.
//!
//! SLURM refuses array indices at or above `MaxArraySize` (default 1001, so indices
//! 0..=1000). The worker does not need its index (it leases tasks from the coordinator),
//! so every submission simply uses indices from 0: `total` workers become chunks
//! `(0, min(max - 1, remaining - 1))`, each its own sbatch. It only computes the
//! chunks: submitting them is the caller's.

/// Why an array cannot be split.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ArrayError {
    /// `MaxArraySize = 0`: the cluster does not allow job arrays.
    #[error("this cluster does not allow job arrays (MaxArraySize = 0)")]
    ArraysDisabled,
}

/// The inclusive index ranges of the submissions that together run `total` array
/// elements, no index reaching `max_array_size`. `total = 0` gives no submission.
pub fn split_array(total: u64, max_array_size: u64) -> Result<Vec<(u64, u64)>, ArrayError> {
    if total == 0 {
        return Ok(Vec::new());
    }
    if max_array_size == 0 {
        return Err(ArrayError::ArraysDisabled);
    }
    let mut chunks = Vec::with_capacity(usize::try_from(total.div_ceil(max_array_size)).unwrap_or(0));
    let mut remaining = total;
    while remaining > 0 {
        let size = remaining.min(max_array_size);
        chunks.push((0, size - 1));
        remaining -= size;
    }
    Ok(chunks)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn total(chunks: &[(u64, u64)]) -> u64 {
        chunks.iter().map(|(a, b)| b - a + 1).sum()
    }

    #[test]
    fn zero_gives_nothing() {
        assert_eq!(split_array(0, 1001), Ok(vec![]));
        assert_eq!(split_array(0, 0), Ok(vec![]));
    }

    #[test]
    fn below_equal_and_just_above_the_maximum() {
        assert_eq!(split_array(1, 1001), Ok(vec![(0, 0)]));
        assert_eq!(split_array(10, 1001), Ok(vec![(0, 9)]));
        assert_eq!(split_array(1001, 1001), Ok(vec![(0, 1000)]));
        assert_eq!(split_array(1002, 1001), Ok(vec![(0, 1000), (0, 0)]));
        assert_eq!(split_array(3, 1), Ok(vec![(0, 0), (0, 0), (0, 0)]));
    }

    #[test]
    fn large_arrays_cover_every_element_and_no_index_reaches_the_maximum() {
        for (n, max) in [(2500, 1001), (1_000_000, 1001), (40_001, 40_000), (7, 2)] {
            let chunks = split_array(n, max).unwrap_or_default();
            assert_eq!(total(&chunks), n);
            assert!(chunks.iter().all(|&(a, b)| a == 0 && b < max));
            assert_eq!(chunks.len() as u64, n.div_ceil(max));
        }
        assert_eq!(split_array(2500, 1001), Ok(vec![(0, 1000), (0, 1000), (0, 497)]));
    }

    #[test]
    fn arrays_disabled() {
        assert_eq!(split_array(5, 0), Err(ArrayError::ArraysDisabled));
    }
}
