//! Counts by reason, in fixed storage, for the report's refusal maps.

use std::collections::BTreeMap;

/// Counts by reason, in fixed storage (no allocation when counting).
#[derive(Debug, Clone, Default)]
pub(crate) struct ReasonCounts {
    entries: [(&'static str, u64); 16],
    len: usize,
}

impl ReasonCounts {
    pub(crate) fn add(&mut self, reason: &'static str) {
        for e in &mut self.entries[..self.len] {
            if e.0 == reason {
                e.1 += 1;
                return;
            }
        }
        if self.len < self.entries.len() {
            self.entries[self.len] = (reason, 1);
            self.len += 1;
        }
    }

    /// The counts by reason, for the report (off the loop: allocates).
    pub(crate) fn to_map(&self) -> BTreeMap<String, u64> {
        self.entries[..self.len].iter().map(|(k, v)| (k.to_string(), *v)).collect()
    }

    pub(crate) fn total(&self) -> u64 {
        self.entries[..self.len].iter().map(|e| e.1).sum()
    }
}
