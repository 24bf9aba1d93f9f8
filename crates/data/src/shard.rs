//! Shards of a job: shard `I` of `N` is a contiguous block of the job's items, the same on
//! every machine, so that `N` jobs of a cluster's job array (`--shard $SLURM_ARRAY_TASK_ID/N`)
//! together do exactly the unsharded job's work and their outputs merge back into it.
//!
//! The items of a job are listed in a fixed order first (a dataset's manifest order after the
//! split and the limit; GRAB's files sorted by subject and name), and shard `I` of `N` takes
//! positions `⌊I·n/N⌋ .. ⌊(I+1)·n/N⌋` of the `n` items: blocks that differ in size by at most
//! one, in order, so that concatenating shards `0..N` gives the whole list back. Anything a job
//! derives from an item's position (the seed of a generated sequence) uses its position in
//! the whole list, not in the shard.
//!
//! ```
//! use flowhoi_data::shard::Shard;
//! let s: Shard = "1/3".parse()?;
//! assert_eq!(s.range(10), 3..6);
//! let whole: Vec<_> = (0..3).flat_map(|i| Shard::new(i, 3).unwrap().range(10)).collect();
//! assert_eq!(whole, (0..10).collect::<Vec<_>>());
//! # Ok::<(), flowhoi_data::shard::ShardError>(())
//! ```

use std::fmt;
use std::ops::Range;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Shard `index` of `count` (0-based: `0 ≤ index < count`, as a job array `--array=0-(N-1)`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Shard {
    index: usize,
    count: usize,
}

/// A shard that cannot exist, or text that does not name one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShardError {
    /// `count` is 0 or `index` is not below it.
    #[error("shard {index}/{count}: {}", out_of_range(*index, *count))]
    OutOfRange {
        /// The index given.
        index: usize,
        /// The count given.
        count: usize,
    },
    /// Text that is not `I/N` with two whole numbers.
    #[error("shard {text:?}: expected I/N, two whole numbers (e.g. 0/4)")]
    Syntax {
        /// The text.
        text: String,
    },
}

fn out_of_range(index: usize, count: usize) -> String {
    if count == 0 {
        "there must be at least one shard".into()
    } else {
        format!(
            "index {index} is not below the count (0-based: 0/{count} .. {}/{count})",
            count - 1
        )
    }
}

impl Shard {
    /// The whole job as one shard (`0/1`).
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count`.
    ///
    /// # Errors
    /// [`ShardError::OutOfRange`] unless `index < count`.
    pub fn new(index: usize, count: usize) -> Result<Self, ShardError> {
        if index < count {
            Ok(Shard { index, count })
        } else {
            Err(ShardError::OutOfRange { index, count })
        }
    }

    /// The shard's index (0-based).
    pub fn index(&self) -> usize {
        self.index
    }

    /// The number of shards.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Whether this is the whole job (`0/1`).
    pub fn is_whole(&self) -> bool {
        self.count == 1
    }

    /// The positions of the shard's items among `n` items: `⌊I·n/N⌋ .. ⌊(I+1)·n/N⌋` (empty when
    /// there are fewer items than shards and this one gets none).
    pub fn range(&self, n: usize) -> Range<usize> {
        // u128: I·n cannot overflow for any usize n.
        let at = |i: usize| ((i as u128 * n as u128) / self.count as u128) as usize;
        at(self.index)..at(self.index + 1)
    }

    /// The shard's items of `items`, with the position of the first one in `items` (what a job
    /// adds to a shard-local position to get the whole list's).
    pub fn take<T>(&self, mut items: Vec<T>) -> (usize, Vec<T>) {
        let r = self.range(items.len());
        items.truncate(r.end);
        let rest = items.split_off(r.start);
        (r.start, rest)
    }
}

impl Default for Shard {
    fn default() -> Self {
        Shard::WHOLE
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = ShardError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let syntax = || ShardError::Syntax { text: s.into() };
        let (i, n) = s.trim().split_once('/').ok_or_else(syntax)?;
        let num = |t: &str| {
            let t = t.trim();
            if t.is_empty() || !t.bytes().all(|b| b.is_ascii_digit()) {
                return Err(syntax());
            }
            t.parse::<usize>().map_err(|_| syntax())
        };
        Shard::new(num(i)?, num(n)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_every_length_in_order() {
        for n in 0..40 {
            for count in 1..9 {
                let mut all = Vec::new();
                let mut sizes = Vec::new();
                for i in 0..count {
                    let r = Shard::new(i, count).unwrap().range(n);
                    sizes.push(r.len());
                    all.extend(r);
                }
                assert_eq!(all, (0..n).collect::<Vec<_>>(), "n {n}, count {count}");
                let (lo, hi) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
                assert!(hi - lo <= 1, "n {n}, count {count}: sizes {sizes:?}");
            }
        }
    }

    #[test]
    fn take_returns_the_block_and_its_offset() {
        let s = Shard::new(2, 4).unwrap();
        assert_eq!(s.take((0..10).collect::<Vec<_>>()), (5, vec![5, 6]));
        assert_eq!(Shard::WHOLE.take(vec!['a', 'b']), (0, vec!['a', 'b']));
        assert_eq!(Shard::new(3, 5).unwrap().take(vec![1, 2]), (1, vec![]));
    }

    #[test]
    fn parses_and_refuses() {
        assert_eq!("3/8".parse::<Shard>().unwrap(), Shard::new(3, 8).unwrap());
        assert_eq!(" 0 / 1 ".parse::<Shard>().unwrap(), Shard::WHOLE);
        assert_eq!(Shard::new(3, 8).unwrap().to_string(), "3/8");
        for bad in ["", "3", "3/", "/4", "a/4", "-1/4", "1.5/4", "1/4/5", "+1/4"] {
            assert!(
                matches!(bad.parse::<Shard>(), Err(ShardError::Syntax { .. })),
                "{bad:?}"
            );
        }
        for (i, n) in [(4, 4), (0, 0), (9, 2)] {
            let e = format!("{i}/{n}").parse::<Shard>().unwrap_err();
            assert_eq!(e, ShardError::OutOfRange { index: i, count: n });
        }
        assert!(
            Shard::new(4, 4)
                .unwrap_err()
                .to_string()
                .contains("0/4 .. 3/4")
        );
        let big = format!("{}/{}", usize::MAX - 1, usize::MAX);
        let s: Shard = big.parse().unwrap();
        assert_eq!(s.range(usize::MAX).len(), 1);
    }
}
