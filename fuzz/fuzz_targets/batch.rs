//! A transition batch as the learner receives it. The first byte picks the carrier: even, a
//! gRPC `TransitionBlock` (protobuf, the rest of the input); odd, the shared-memory form (a
//! `BatchHeader` of 60 little-endian bytes and the f32 payload). What the learner's check
//! accepts must decode into a batch of exactly that many transitions, holding exactly the
//! payload's values.
#![no_main]

use libfuzzer_sys::fuzz_target;
use prost::Message;
use strata_proto::v1;
use strata_transport::wire::{BatchHeader, block_payload, decode, validate};

const MAX_BATCH: usize = 1024;

fn shared_memory(bytes: &[u8]) -> Option<(BatchHeader, Vec<f32>)> {
    let (head, payload) = bytes.split_at_checked(60)?;
    let u64_at = |i: usize| u64::from_le_bytes(head[i..i + 8].try_into().unwrap());
    let u32_at = |i: usize| u32::from_le_bytes(head[i..i + 4].try_into().unwrap());
    let header = BatchHeader {
        run: u64_at(0),
        layer: u32_at(8),
        actor: u32_at(12),
        incarnation: u64_at(16),
        sequence: u64_at(24),
        policy_version: u64_at(32),
        count: u32_at(40),
        obs_dim: u32_at(44),
        skill_dim: u32_at(48),
        action_dim: u32_at(52),
        disc_dim: u32_at(56),
    };
    let payload = payload
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    Some((header, payload))
}

fuzz_target!(|data: &[u8]| {
    let Some((&carrier, rest)) = data.split_first() else {
        return;
    };
    let (header, payload) = if carrier % 2 == 0 {
        let Ok(block) = v1::TransitionBlock::decode(rest) else {
            return;
        };
        (BatchHeader::from(&block), block_payload(&block))
    } else {
        let Some(parsed) = shared_memory(rest) else {
            return;
        };
        parsed
    };
    // The learner expects its own run and layer and the dims of its environment; the
    // sender's header is taken as that expectation half the time, so the checks past the
    // dims are reached.
    let expected = if carrier & 2 == 0 {
        header
    } else {
        BatchHeader {
            run: 1,
            layer: 1,
            obs_dim: 2,
            skill_dim: 2,
            action_dim: 2,
            disc_dim: 2,
            ..Default::default()
        }
    };
    if validate(&header, &payload, &expected, MAX_BATCH).is_err() {
        return;
    }
    let batch = decode(&header, &payload);
    assert_eq!(batch.len(), header.count as usize);
    assert!(batch.values().eq(payload.iter().copied()));
});
