//! Fetches MuJoCo 3.17.0 and the MuJoCo model files from PyPI, the only place they may come
//! from, into `<workspace>/.deps` once, and points the linker and the binaries at the library.
//!
//! PyPI ships MuJoCo inside the `mujoco` wheel; the Fetch and Shadow Hand models inside
//! `gymnasium-robotics`, Ant and HalfCheetah inside `gymnasium`. `pip download` fetches the
//! wheels (so a pip mirror configured on the machine is honoured) and Python's zipfile takes
//! out only the files strata uses. Offline: download the three wheels elsewhere and build with
//! `STRATA_WHEELS=DIR`.

use std::path::{Path, PathBuf};
use std::process::Command;

struct Wheel {
    requirement: &'static str,
    /// Folder under `.deps` the members land in.
    dir: &'static str,
    /// The wheel holds a compiled library: ask pip for a Linux wheel of any CPython.
    binary: bool,
    /// (path in the wheel, path under `dir`); a path ending in '/' copies the whole folder.
    members: &'static [(&'static str, &'static str)],
}

const MUJOCO_LIB: &str = "libmujoco.so.3.17.0";

const WHEELS: &[Wheel] = &[
    Wheel {
        requirement: "mujoco==3.17.0",
        dir: "mujoco-3.17.0",
        binary: true,
        members: &[
            ("mujoco/libmujoco.so.3.17.0", "lib/libmujoco.so.3.17.0"),
            ("mujoco-3.17.0.dist-info/licenses/LICENSE", "LICENSE"),
            (
                "mujoco-3.17.0.dist-info/licenses/LICENSES_THIRD_PARTY.md",
                "LICENSES_THIRD_PARTY.md",
            ),
        ],
    },
    Wheel {
        requirement: "gymnasium-robotics==1.4.2",
        dir: "gymnasium-robotics-1.4.2",
        binary: false,
        members: &[
            ("gymnasium_robotics/envs/assets/fetch/", "assets/fetch/"),
            ("gymnasium_robotics/envs/assets/hand/", "assets/hand/"),
            ("gymnasium_robotics/envs/assets/stls/", "assets/stls/"),
            (
                "gymnasium_robotics/envs/assets/textures/",
                "assets/textures/",
            ),
            (
                "gymnasium_robotics/envs/assets/LICENSE.md",
                "assets/LICENSE.md",
            ),
            (
                "gymnasium_robotics-1.4.2.dist-info/licenses/LICENSE",
                "LICENSE",
            ),
        ],
    },
    Wheel {
        requirement: "gymnasium==1.4.0",
        dir: "gymnasium-1.4.0",
        binary: false,
        members: &[
            ("gymnasium/envs/mujoco/assets/ant.xml", "assets/ant.xml"),
            (
                "gymnasium/envs/mujoco/assets/half_cheetah.xml",
                "assets/half_cheetah.xml",
            ),
            ("gymnasium-1.4.0.dist-info/licenses/LICENSE", "LICENSE"),
        ],
    },
];

/// Extracts `(src, dst)` members of a wheel; stdlib only, so any python3 with pip will do.
const EXTRACT: &str = r#"
import os, sys, zipfile
wheel, dest, pairs = sys.argv[1], sys.argv[2], sys.argv[3:]
with zipfile.ZipFile(wheel) as z:
    names = [n for n in z.namelist() if not n.endswith("/")]
    for src, dst in zip(pairs[::2], pairs[1::2]):
        hits = [n for n in names if (n.startswith(src) if src.endswith("/") else n == src)]
        if not hits:
            sys.exit(f"{wheel} has no {src}")
        for n in hits:
            out = os.path.join(dest, dst + n[len(src):])
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with z.open(n) as f, open(out, "wb") as g:
                g.write(f.read())
"#;

const STAMP: &str = ".complete";

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    for var in ["STRATA_DEPS_DIR", "STRATA_WHEELS", "PYTHON"] {
        println!("cargo::rerun-if-env-changed={var}");
    }
    let deps = match std::env::var_os("STRATA_DEPS_DIR") {
        Some(dir) => PathBuf::from(dir),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../.deps"),
    };
    if let Err(message) = std::fs::create_dir_all(&deps)
        .map_err(|e| e.to_string())
        .and_then(|_| fetch_all(&deps))
    {
        println!(
            "cargo::error=could not fetch MuJoCo and its models from PyPI into {}: {message}",
            deps.display()
        );
        println!(
            "cargo::error=strata needs python3 with pip and PyPI (or the mirror pip is configured for) once, at build \
             time. Offline: `pip download --no-deps --only-binary=:all: --platform manylinux_2_28_x86_64 \
             --python-version 3.11 mujoco==3.17.0 gymnasium-robotics==1.4.2 gymnasium==1.4.0 -d DIR` on another \
             machine, copy DIR here and build with STRATA_WHEELS=DIR."
        );
        std::process::exit(1);
    }
    let deps = deps.canonicalize().unwrap_or(deps);
    let lib = deps.join(WHEELS[0].dir).join("lib");
    // The linker script in actor/link names the versioned library; this is where it is.
    println!("cargo::rustc-link-search=native={}", lib.display());
    // This crate's own tests; crates with binaries read `lib_dir` in actor/rpath.rs.
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", lib.display());
    println!("cargo::metadata=lib_dir={}", lib.display());
    println!("cargo::rustc-env=STRATA_DEPS_DIR={}", deps.display());
    println!(
        "cargo::rustc-env=STRATA_ROBOTICS_ASSETS={}/assets",
        WHEELS[1].dir
    );
    println!(
        "cargo::rustc-env=STRATA_GYMNASIUM_ASSETS={}/assets",
        WHEELS[2].dir
    );
    println!(
        "cargo::rustc-env=STRATA_MUJOCO_LIB={}",
        lib.join(MUJOCO_LIB).display()
    );
    for wheel in WHEELS {
        println!(
            "cargo::rerun-if-changed={}",
            deps.join(wheel.dir).join(STAMP).display()
        );
    }
}

fn fetch_all(deps: &Path) -> Result<(), String> {
    for wheel in WHEELS {
        let target = deps.join(wheel.dir);
        if target.join(STAMP).is_file() {
            continue;
        }
        // Staged beside the target and renamed into place: an interrupted build leaves no
        // half-extracted folder behind that a later build would trust.
        let staging = deps.join(format!(".{}.partial-{}", wheel.dir, std::process::id()));
        let result = fetch(wheel, &staging).and_then(|files| {
            std::fs::write(files.join(STAMP), wheel.requirement).map_err(|e| e.to_string())?;
            if target.exists() {
                std::fs::remove_dir_all(&target)
                    .map_err(|e| format!("removing stale {}: {e}", target.display()))?;
            }
            std::fs::rename(&files, &target)
                .map_err(|e| format!("moving into {}: {e}", target.display()))
        });
        let _ = std::fs::remove_dir_all(&staging);
        result.map_err(|e| format!("{}: {e}", wheel.requirement))?;
    }
    Ok(())
}

/// Downloads one wheel and extracts its members; returns the folder holding them.
fn fetch(wheel: &Wheel, staging: &Path) -> Result<PathBuf, String> {
    let download = staging.join("wheel");
    let files = staging.join("files");
    std::fs::create_dir_all(&download).map_err(|e| e.to_string())?;
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let mut pip = Command::new(&python);
    pip.args([
        "-m",
        "pip",
        "download",
        "--no-deps",
        "--only-binary=:all:",
        "--disable-pip-version-check",
        "--quiet",
    ])
    .arg("--dest")
    .arg(&download);
    if wheel.binary {
        let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_else(|_| "x86_64".into());
        pip.args([
            "--platform",
            &format!("manylinux_2_28_{arch}"),
            "--python-version",
            "3.11",
        ]);
        pip.args(["--implementation", "cp", "--abi", "cp311"]);
    }
    if let Some(wheels) = std::env::var_os("STRATA_WHEELS") {
        pip.args(["--no-index", "--find-links"]).arg(wheels);
    }
    run(pip.arg(wheel.requirement), &python)?;
    let file = std::fs::read_dir(&download)
        .map_err(|e| e.to_string())?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "whl"))
        .ok_or("pip reported success but left no wheel")?;
    let mut extract = Command::new(&python);
    extract.args(["-c", EXTRACT]).arg(&file).arg(&files);
    for (src, dst) in wheel.members {
        extract.args([src, dst]);
    }
    run(&mut extract, &python)?;
    Ok(files)
}

fn run(command: &mut Command, python: &str) -> Result<(), String> {
    let out = command
        .output()
        .map_err(|e| format!("cannot start {python}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{python} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}
