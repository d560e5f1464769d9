//! A config as StartRun and `strata train` take it: TOML text, then `--set` overrides, all
//! separated by NUL bytes. Whatever parses must also survive what the coordinator does with
//! it: a memory estimate, and the round trip through the resolved TOML it sends to its
//! learners and actors, which must give back the same config.
#![no_main]

use libfuzzer_sys::fuzz_target;
use strata_core::config::Config;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let mut parts = text.split('\0');
    let toml = parts.next().unwrap_or_default();
    let overrides: Vec<String> = parts.map(str::to_string).collect();
    let Ok(config) = Config::from_toml(toml, &overrides) else {
        return;
    };
    let _ = config.memory_estimate();
    let resolved = config.to_toml().expect("a valid config is written as TOML");
    let again = Config::from_toml(&resolved, &[])
        .unwrap_or_else(|e| panic!("the resolved config does not parse: {e}\n{resolved}"));
    assert_eq!(again, config, "the resolved config differs:\n{resolved}");
});
