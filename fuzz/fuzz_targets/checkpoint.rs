//! A checkpoint directory as `strata train --resume` and a restarted learner find it, read
//! and restored into a learner of `fuzz/seeds/tiny.toml`. The input: a flags byte, then the
//! tensors file and the state file, each after its u32 little-endian length, then the
//! checksums file. Flag bit 0: write the true checksums instead (so that the parsers behind
//! the checksum are reached); bit 1: write no `latest`. Damage must come back as an error,
//! never a panic, an abort or an allocation past the input's size.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::cell::RefCell;
use strata_core::config::Config;
use strata_core::run_dir::{CheckpointsDir, RunDir};
use strata_learner::Learner;
use strata_learner::checkpoint::load_latest;
use strata_learner::snapshot::Checkpointable;

struct Fixture {
    _tmp: tempfile::TempDir,
    dir: CheckpointsDir,
    learner: Learner,
}

thread_local! {
    static FIXTURE: RefCell<Fixture> = RefCell::new({
        let config = Config::from_toml(include_str!("../seeds/tiny.toml"), &[]).unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let dir = RunDir::new(tmp.path()).layer(1, 1).checkpoints();
        let learner = Learner::new(&config, 2, 2, 1).unwrap();
        Fixture { _tmp: tmp, dir, learner }
    });
}

fn take<'a>(bytes: &mut &'a [u8]) -> Option<&'a [u8]> {
    let (len, rest) = bytes.split_at_checked(4)?;
    let len = u32::from_le_bytes(len.try_into().unwrap()) as usize;
    let (part, rest) = rest.split_at_checked(len.min(rest.len()))?;
    *bytes = rest;
    Some(part)
}

fuzz_target!(|data: &[u8]| {
    let Some((&flags, mut rest)) = data.split_first() else {
        return;
    };
    let (Some(tensors), Some(state)) = (take(&mut rest), take(&mut rest)) else {
        return;
    };
    FIXTURE.with_borrow_mut(|f| {
        let _ = std::fs::remove_dir_all(f.dir.root());
        let checkpoint = f.dir.epoch(1);
        std::fs::create_dir_all(checkpoint.root()).unwrap();
        std::fs::write(checkpoint.tensors(), tensors).unwrap();
        std::fs::write(checkpoint.state(), state).unwrap();
        if flags & 1 == 1 {
            checkpoint.write_checksums().unwrap();
        } else if !rest.is_empty() {
            std::fs::write(checkpoint.checksums(), rest).unwrap();
        }
        if flags & 2 == 0 {
            std::fs::write(f.dir.latest_file(), CheckpointsDir::name(1)).unwrap();
        }
        if let Ok((_, snap)) = load_latest(&f.dir) {
            let _ = f.learner.restore(&snap);
        }
    });
});
