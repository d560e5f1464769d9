//! What a transition batch and a weights sample look like on the wire.
//!
//! A transition batch travels as a [`BatchHeader`] (the iceoryx2 user header, or the fields
//! of a gRPC `TransitionBlock`) and a `[f32]` payload holding the batch's fields one after
//! another, each row-major: `obs (count x obs_dim) | skill (count x skill_dim) | action
//! (count x action_dim) | next_obs (count x obs_dim) | disc_obs (count x disc_dim) |
//! disc_next (count x disc_dim) | done (count) | steps_left (count)`
//! ([`TransitionBatch::values`]). Policy weights travel as a
//! [`WeightsHeader`] and the safetensors bytes. Whatever carried a batch, the learner
//! [`validate`]s it before it [`decode`]s it.

use crate::TransitionBatch;
use iceoryx2::prelude::ZeroCopySend;
use strata_proto::v1;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct BatchHeader {
    pub run: u64,
    pub layer: u32,
    pub actor: u32,
    /// Changes when the actor process restarts, so its sequence may start again at 0.
    pub incarnation: u64,
    /// Per actor and incarnation: 0, 1, 2, ...
    pub sequence: u64,
    /// The version of the policy that produced the batch.
    pub policy_version: u64,
    pub count: u32,
    pub obs_dim: u32,
    pub skill_dim: u32,
    pub action_dim: u32,
    /// What the discriminator sees of a state (of the one the action was chosen in, and of
    /// the next).
    pub disc_dim: u32,
}

impl BatchHeader {
    /// Floats per transition on the wire.
    pub fn row_len(&self) -> usize {
        2 * self.obs_dim as usize
            + self.skill_dim as usize
            + self.action_dim as usize
            + 2 * self.disc_dim as usize
            + 2
    }

    /// The payload length this header announces.
    pub fn payload_len(&self) -> usize {
        self.count as usize * self.row_len()
    }

    /// (obs, skill, action, disc) widths.
    pub fn dims(&self) -> (usize, usize, usize, usize) {
        (
            self.obs_dim as usize,
            self.skill_dim as usize,
            self.action_dim as usize,
            self.disc_dim as usize,
        )
    }

    /// `batch` on a gRPC stream, under this header (its count and policy version are the
    /// batch's).
    pub fn to_block(&self, batch: &TransitionBatch) -> v1::TransitionBlock {
        v1::TransitionBlock {
            run: self.run,
            layer: self.layer,
            actor: self.actor,
            incarnation: self.incarnation,
            sequence: self.sequence,
            policy_version: batch.policy_version,
            count: batch.len() as u32,
            obs_dim: self.obs_dim,
            skill_dim: self.skill_dim,
            action_dim: self.action_dim,
            disc_dim: self.disc_dim,
            payload: batch.values().flat_map(f32::to_le_bytes).collect(),
        }
    }
}

impl From<&v1::TransitionBlock> for BatchHeader {
    fn from(b: &v1::TransitionBlock) -> Self {
        Self {
            run: b.run,
            layer: b.layer,
            actor: b.actor,
            incarnation: b.incarnation,
            sequence: b.sequence,
            policy_version: b.policy_version,
            count: b.count,
            obs_dim: b.obs_dim,
            skill_dim: b.skill_dim,
            action_dim: b.action_dim,
            disc_dim: b.disc_dim,
        }
    }
}

/// A gRPC block's payload as floats (a length that is not whole floats leaves the rest out,
/// which [`validate`] then refuses).
pub fn block_payload(block: &v1::TransitionBlock) -> Vec<f32> {
    block
        .payload
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct WeightsHeader {
    pub run: u64,
    pub layer: u32,
    pub version: u64,
    /// FNV-1a of the payload, so a torn or foreign sample is refused rather than loaded.
    pub checksum: u64,
}

/// Why a batch is refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Rejected {
    #[error("run {run} layer {layer} on the stream of run {expected_run} layer {expected_layer}")]
    ForeignStream {
        run: u64,
        layer: u32,
        expected_run: u64,
        expected_layer: u32,
    },
    #[error("dims (obs, skill, action, disc) {found:?}, expected {expected:?}")]
    Dims {
        found: (usize, usize, usize, usize),
        expected: (usize, usize, usize, usize),
    },
    #[error("count {count} outside 1..={max}")]
    Count { count: u32, max: usize },
    #[error("payload of {found} floats, the header announces {announced}")]
    Length { found: usize, announced: usize },
    #[error("non-finite value {value} at float {at}")]
    NonFinite { value: f32, at: usize },
    #[error("done flags disagree with steps_left")]
    DoneFlags,
    /// A batch claiming another actor than the stream it came on.
    #[error("actor {actor} on the stream of actor slot {slot}")]
    Slot { actor: u32, slot: u32 },
}

/// Whether `payload` under `header` is a batch of the stream `expected` describes (its run,
/// layer and widths), at most `max_batch` long.
pub fn validate(
    header: &BatchHeader,
    payload: &[f32],
    expected: &BatchHeader,
    max_batch: usize,
) -> Result<(), Rejected> {
    if (header.run, header.layer) != (expected.run, expected.layer) {
        return Err(Rejected::ForeignStream {
            run: header.run,
            layer: header.layer,
            expected_run: expected.run,
            expected_layer: expected.layer,
        });
    }
    if header.dims() != expected.dims() {
        return Err(Rejected::Dims {
            found: header.dims(),
            expected: expected.dims(),
        });
    }
    if header.count == 0 || header.count as usize > max_batch {
        return Err(Rejected::Count {
            count: header.count,
            max: max_batch,
        });
    }
    if payload.len() != header.payload_len() {
        return Err(Rejected::Length {
            found: payload.len(),
            announced: header.payload_len(),
        });
    }
    if let Some(at) = payload.iter().position(|v| !v.is_finite()) {
        return Err(Rejected::NonFinite {
            value: payload[at],
            at,
        });
    }
    let n = header.count as usize;
    let (done, left) = payload[payload.len() - 2 * n..].split_at(n);
    let consistent = |(&d, &l): (&f32, &f32)| {
        l >= 1.0 && l.fract() == 0.0 && d == if l == 1.0 { 1.0 } else { 0.0 }
    };
    if !done.iter().zip(left).all(consistent) {
        return Err(Rejected::DoneFlags);
    }
    Ok(())
}

/// A payload that passed [`validate`], as a batch (whatever carried it).
pub fn decode(header: &BatchHeader, payload: &[f32]) -> TransitionBatch {
    TransitionBatch::from_values(
        header.dims(),
        header.count as usize,
        payload,
        header.policy_version,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_length_counts_every_field() {
        let h = BatchHeader {
            count: 10,
            obs_dim: 3,
            skill_dim: 2,
            action_dim: 4,
            disc_dim: 2,
            ..Default::default()
        };
        // obs, skill, action, next_obs, disc_obs, disc_next, done, steps_left.
        assert_eq!(h.row_len(), 3 + 2 + 4 + 3 + 2 + 2 + 1 + 1);
        assert_eq!(h.payload_len(), 180);
        let widths = TransitionBatch::new(3, 2, 4, 2).widths();
        assert_eq!(h.row_len(), widths.iter().sum::<usize>());
    }

    #[test]
    fn a_batch_survives_a_grpc_block() {
        let mut batch = TransitionBatch::new(2, 1, 1, 2);
        batch.push(
            &[1.0, 2.0],
            &[0.5],
            &[-0.5],
            &[3.0, 4.0],
            [&[1.0, 2.0], &[3.0, 4.0]],
            1,
        );
        batch.push(
            &[3.0, 4.0],
            &[0.5],
            &[0.25],
            &[5.0, 6.0],
            [&[3.0, 4.0], &[5.0, 6.0]],
            2,
        );
        batch.policy_version = 9;
        let header = BatchHeader {
            run: 1,
            layer: 2,
            obs_dim: 2,
            skill_dim: 1,
            action_dim: 1,
            disc_dim: 2,
            ..Default::default()
        };
        let block = header.to_block(&batch);
        let back = BatchHeader::from(&block);
        let payload = block_payload(&block);
        validate(&back, &payload, &header, 8).unwrap();
        assert_eq!(decode(&back, &payload), batch);
        let short = v1::TransitionBlock {
            payload: block.payload[..block.payload.len() - 2].to_vec(),
            ..block
        };
        assert!(matches!(
            validate(&back, &block_payload(&short), &header, 8),
            Err(Rejected::Length { .. })
        ));
    }
}
