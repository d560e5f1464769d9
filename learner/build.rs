// The learner's tests link MuJoCo through strata-actor, whose build fetched it: find it there
// without LD_LIBRARY_PATH.
fn main() {
    if let Ok(dir) = std::env::var("DEP_STRATA_MUJOCO_LIB_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
