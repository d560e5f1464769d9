//! Build script of the crates whose binaries and tests link MuJoCo: embeds the folder that
//! actor/build.rs put the library in, so they run without LD_LIBRARY_PATH.
fn main() {
    if let Ok(dir) = std::env::var("DEP_STRATA_MUJOCO_LIB_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
