//! Picks a fixed number of frames spread evenly over a flight whose length is not known in
//! advance (the strip of `--out`): every `every`-th frame is kept, and when four times the
//! wanted number are held, every other one is dropped and `every` doubles, so memory stays
//! bounded and the kept frames stay evenly spaced for the final pick.

/// The evenly spaced sample; see the module docs.
#[derive(Debug, Clone)]
pub struct EvenSample<T> {
    wanted: usize,
    every: u64,
    kept: Vec<T>,
}

impl<T> EvenSample<T> {
    /// Keeps `wanted` items in the end (0: none).
    pub fn new(wanted: usize) -> Self {
        Self {
            wanted,
            every: 1,
            kept: Vec::new(),
        }
    }

    /// Offers item number `index` (0, 1, 2, ... in order); `make` runs only if it is kept.
    pub fn offer(&mut self, index: u64, make: impl FnOnce() -> T) {
        if self.wanted == 0 || !index.is_multiple_of(self.every) {
            return;
        }
        self.kept.push(make());
        if self.kept.len() >= 4 * self.wanted {
            // Indices kept are the multiples of `every`: keep those of `2 * every`.
            let mut k = 0;
            self.kept.retain(|_| {
                k += 1;
                k % 2 == 1
            });
            self.every *= 2;
        }
    }

    /// The `wanted` items (fewer if fewer were offered), evenly spaced, the first and the last
    /// kept among them.
    pub fn picked(&self) -> impl Iterator<Item = &T> + '_ {
        let (n, wanted) = (self.kept.len(), self.wanted);
        let picks: Vec<usize> = match wanted {
            _ if n <= wanted => (0..n).collect(),
            1 => vec![0],
            w => (0..w).map(|i| i * (n - 1) / (w - 1)).collect(),
        };
        picks.into_iter().map(move |i| &self.kept[i])
    }
}

impl<T> Default for EvenSample<T> {
    /// Keeps nothing.
    fn default() -> Self {
        Self::new(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(wanted: usize, offered: u64) -> Vec<u64> {
        let mut s = EvenSample::new(wanted);
        for i in 0..offered {
            s.offer(i, || i);
        }
        s.picked().copied().collect()
    }

    #[test]
    fn the_items_kept_span_the_whole_run_evenly_whatever_its_length() {
        for offered in [24, 40, 365, 4500] {
            let kept = sample(6, offered);
            assert_eq!(kept.len(), 6, "{offered}: {kept:?}");
            assert_eq!(kept[0], 0);
            // The last kept lies in the last eighth of the run, and no gap is more than half
            // as long again as another.
            assert!(kept[5] * 8 >= (offered - 1) * 7, "{offered}: {kept:?}");
            let gaps: Vec<u64> = kept.windows(2).map(|w| w[1] - w[0]).collect();
            let (low, high) = (gaps.iter().min().unwrap(), gaps.iter().max().unwrap());
            assert!(2 * high <= 3 * low, "{offered}: {gaps:?}");
        }
        // Fewer than four times as many as wanted: the first and the last, the rest between.
        let kept = sample(6, 7);
        assert_eq!((kept.len(), kept[0], kept[5]), (6, 0, 6));
    }

    #[test]
    fn short_runs_keep_everything_and_zero_keeps_nothing() {
        assert_eq!(sample(6, 4), vec![0, 1, 2, 3]);
        assert!(sample(0, 100).is_empty());
        assert_eq!(sample(1, 100), vec![0]);
    }

    #[test]
    fn memory_stays_bounded() {
        let mut s = EvenSample::new(6);
        for i in 0..100_000 {
            s.offer(i, || i);
            assert!(s.kept.len() < 24);
        }
    }
}
