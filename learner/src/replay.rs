//! A FIFO ring of transitions. The SAC replay buffer and the discriminator's on-policy
//! FIFO (the last `buffer_size` transitions) are both one of these.

use crate::snapshot::{Checkpointable, Snapshot, SnapshotError};
use candle_core::{Device, Tensor};
use strata_core::Rng;
use strata_transport::FIELD_NAMES;
use strata_transport::TransitionBatch;

pub struct Replay {
    name: String,
    capacity: usize,
    /// Next slot to overwrite once full.
    head: usize,
    data: TransitionBatch,
}

impl Replay {
    /// `empty`: a batch with the widths the ring holds.
    pub fn new(name: &str, capacity: usize, empty: TransitionBatch) -> Self {
        Self {
            name: name.into(),
            capacity,
            head: 0,
            data: empty,
        }
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    pub fn push(&mut self, batch: &TransitionBatch) {
        for i in 0..batch.len() {
            if self.data.len() < self.capacity {
                self.data.push_row(batch, i);
            } else {
                self.data.set_row(self.head, batch, i);
                self.head = (self.head + 1) % self.capacity;
            }
        }
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample(&self, n: usize, rng: &mut Rng) -> TransitionBatch {
        let d = &self.data;
        let mut out = TransitionBatch::new(d.obs_dim, d.skill_dim, d.action_dim, d.disc_dim);
        for _ in 0..n {
            out.push_row(d, rng.below(d.len()));
        }
        out
    }
}

impl Checkpointable for Replay {
    fn save(&self, snap: &mut Snapshot) -> Result<(), SnapshotError> {
        let d = &self.data;
        let n = d.len();
        snap.put(&format!("{}/len", self.name), &n)?;
        snap.put(&format!("{}/head", self.name), &self.head)?;
        if n > 0 {
            for ((values, w), field) in d.fields().into_iter().zip(FIELD_NAMES) {
                let t = Tensor::from_slice(values, (n, w), &Device::Cpu)?;
                snap.put_tensor(format!("{}/{field}", self.name), &t)?;
            }
        }
        Ok(())
    }

    fn restore(&mut self, snap: &Snapshot) -> Result<(), SnapshotError> {
        let n: usize = snap.get(&format!("{}/len", self.name))?;
        let head: usize = snap.get(&format!("{}/head", self.name))?;
        if n > self.capacity || head >= self.capacity.max(1) {
            return Err(SnapshotError::Mismatch {
                name: self.name.clone(),
                message: format!(
                    "{n} transitions (head {head}) do not fit capacity {}",
                    self.capacity
                ),
            });
        }
        let d = &self.data;
        let mut values = Vec::new();
        if n > 0 {
            for (w, field) in d.widths().into_iter().zip(FIELD_NAMES) {
                let name = format!("{}/{field}", self.name);
                let t = snap.tensor(&name)?;
                if t.elem_count() != n * w {
                    return Err(SnapshotError::Mismatch {
                        name,
                        message: format!("{} values, expected {}", t.elem_count(), n * w),
                    });
                }
                values.extend(t.flatten_all()?.to_vec1::<f32>()?);
            }
        }
        let widths = (d.obs_dim, d.skill_dim, d.action_dim, d.disc_dim);
        self.data = TransitionBatch::from_values(widths, n, &values, d.policy_version);
        self.head = head;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(range: std::ops::Range<usize>) -> TransitionBatch {
        let mut b = TransitionBatch::new(1, 1, 1, 2);
        for i in range {
            let v = i as f32;
            b.push(
                &[v],
                &[v],
                &[v],
                &[v],
                [&[-v, v], &[v, -v]],
                if i % 2 == 0 { 1 } else { 2 },
            );
        }
        b
    }

    #[test]
    fn keeps_the_most_recent_capacity_transitions() {
        let mut r = Replay::new("r", 5, TransitionBatch::new(1, 1, 1, 2));
        r.push(&batch(0..3));
        r.push(&batch(3..9));
        assert_eq!(r.len(), 5);
        let mut kept = r.data.obs.clone();
        kept.sort_by(f32::total_cmp);
        assert_eq!(kept, vec![4.0, 5.0, 6.0, 7.0, 8.0]);
        let s = r.sample(100, &mut Rng::new(0));
        assert!(s.obs.iter().all(|&v| v >= 4.0));
        for i in 0..100 {
            assert_eq!(s.done[i] == 1.0, (s.obs[i] as usize).is_multiple_of(2));
        }
    }

    #[test]
    fn survives_a_snapshot() {
        let mut r = Replay::new("r", 5, TransitionBatch::new(1, 1, 1, 2));
        r.push(&batch(0..7));
        let mut snap = Snapshot::default();
        r.save(&mut snap).unwrap();
        let mut back = Replay::new("r", 5, TransitionBatch::new(1, 1, 1, 2));
        back.restore(&snap).unwrap();
        assert_eq!(back.data, r.data);
        assert_eq!(back.head, r.head);
        let mut small = Replay::new("r", 3, TransitionBatch::new(1, 1, 1, 2));
        assert!(small.restore(&snap).is_err());
    }
}
