//! What strata's processes say to each other. iceoryx2 needs the types it places in shared
//! memory to come from one crate that every side links, so they live here.

pub mod wire;
