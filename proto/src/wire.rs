//! Shared-memory wire types.
//!
//! A transition batch travels as one iceoryx2 sample: a [`BatchHeader`] (the user header)
//! and a `[f32]` payload holding the batch's fields one after another, each row-major:
//! `obs (count x obs_dim) | skill (count x skill_dim) | action (count x action_dim) |
//! next_obs (count x obs_dim) | disc_next (count x disc_dim) | done (count) | steps_left (count)`.
//! Policy weights travel as a [`WeightsHeader`] and the safetensors bytes.

use iceoryx2::prelude::ZeroCopySend;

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
    /// What the discriminator sees of the next state.
    pub disc_dim: u32,
}

impl BatchHeader {
    /// Floats per transition on the wire.
    pub fn row_len(&self) -> usize {
        2 * self.obs_dim as usize
            + self.skill_dim as usize
            + self.action_dim as usize
            + self.disc_dim as usize
            + 2
    }

    /// The payload length this header announces.
    pub fn payload_len(&self) -> usize {
        self.count as usize * self.row_len()
    }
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

/// 64-bit FNV-1a.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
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
        assert_eq!(h.row_len(), 3 + 2 + 4 + 3 + 2 + 1 + 1);
        assert_eq!(h.payload_len(), 160);
    }

    #[test]
    fn fnv1a_known_answers() {
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
