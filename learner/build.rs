// The learner's tests link MuJoCo through strata-actor, whose build fetched it: find it there
// without LD_LIBRARY_PATH. The git commit goes into the runs' provenance.
fn main() {
    // The commit this build comes from, for the runs' provenance.json; none outside a git
    // checkout (a source tarball, an image built without .git).
    let commit = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "unknown".into());
    println!("cargo::rustc-env=STRATA_GIT_COMMIT={commit}");
    // A path that does not exist would rerun this on every build.
    for path in ["../.git/HEAD", "../.git/refs/heads", "../.git/packed-refs"] {
        if std::path::Path::new(path).exists() {
            println!("cargo::rerun-if-changed={path}");
        }
    }
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-env-changed=DEP_STRATA_MUJOCO_LIB_DIR");
    if let Ok(dir) = std::env::var("DEP_STRATA_MUJOCO_LIB_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
