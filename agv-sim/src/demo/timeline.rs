//! Samples of a long demo run over time: HR-step, resident memory of the
//! controller and of the drivers, and the task journal's size, so a soak
//! run shows whether anything grows. At most [`MAX_SAMPLES`] are kept:
//! when full, every other sample is dropped and the spacing doubles.

use std::path::Path;

/// Samples kept.
pub const MAX_SAMPLES: usize = 256;

/// One sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Sample {
    /// HR-step of progress.
    pub step: u64,
    /// Controller VmRSS, kB.
    pub controller_kb: Option<u64>,
    /// Sum of the drivers' VmRSS, kB.
    pub drivers_kb: u64,
    /// Task journal size, bytes.
    pub journal_bytes: u64,
}

/// The samples of one run.
#[derive(Debug, Default)]
pub struct Timeline {
    samples: Vec<Sample>,
    /// Take every `stride`-th offered sample.
    stride: u64,
    offered: u64,
}

impl Timeline {
    /// Offers a sample of `rss` (controller first) and the journal file.
    pub fn offer(&mut self, step: u64, rss: &[Option<u64>], journal: &Path) {
        self.stride = self.stride.max(1);
        self.offered += 1;
        if !(self.offered - 1).is_multiple_of(self.stride) {
            return;
        }
        if self.samples.len() == MAX_SAMPLES {
            let mut k = 0;
            self.samples.retain(|_| {
                k += 1;
                k % 2 == 1
            });
            self.stride *= 2;
        }
        self.samples.push(Sample {
            step,
            controller_kb: rss.first().copied().flatten(),
            drivers_kb: rss.iter().skip(1).flatten().sum(),
            journal_bytes: std::fs::metadata(journal).map_or(0, |m| m.len()),
        });
    }

    /// Largest journal size seen.
    pub fn journal_max(&self) -> u64 {
        self.samples
            .iter()
            .map(|s| s.journal_bytes)
            .max()
            .unwrap_or(0)
    }

    /// The samples as JSON.
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!(self.samples)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_timeline_halves_and_keeps_its_ends_in_order() {
        let mut t = Timeline::default();
        let none = Path::new("/nonexistent/journal");
        for step in 0..10_000 {
            t.offer(step, &[Some(step), Some(1), Some(2)], none);
        }
        assert!(t.samples.len() <= MAX_SAMPLES && t.samples.len() > MAX_SAMPLES / 2);
        assert_eq!(t.samples[0].step, 0);
        assert!(t.samples.windows(2).all(|w| w[0].step < w[1].step));
        assert!(t.samples.last().unwrap().step > 9_000);
        assert_eq!(t.samples[3].drivers_kb, 3);
        assert_eq!(t.journal_max(), 0);
    }
}
