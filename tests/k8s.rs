//! `deploy/k8s` rendered with `kubectl kustomize` and every object validated offline against
//! the Kubernetes API schema (strict: unknown fields are errors) by the PyPI package
//! `kubernetes-validate`, which ships the schemas. No cluster runs here. Where `kubectl` is
//! missing the test says SKIPPED on stderr and passes, except in CI (`CI=true`, set by
//! `.ci/run`), where it fails; on this project's machines it is there.

mod common;

use common::{ok_of, repo, skip_outside_ci};
use std::path::Path;
use std::process::{Command, Output};

/// The Kubernetes version the manifests are checked against (any of the last few works).
const KUBERNETES: &str = "1.30.0";

fn output(program: &Path, args: &[&str]) -> Output {
    Command::new(program)
        .args(args)
        .current_dir(repo())
        .output()
        .unwrap_or_else(|e| panic!("running {}: {e}", program.display()))
}

/// `kubernetes-validate`, in the virtual environment `scripts/setup-test-deps.sh` makes.
fn validator() -> std::path::PathBuf {
    let bin = repo().join(".deps/k8s-validate/bin/kubernetes-validate");
    common::set_up("kubernetes-validate (PyPI)", bin.exists());
    bin
}

fn validate(bin: &Path, manifest: &str) -> Output {
    let file = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(file.path(), manifest).unwrap();
    output(
        bin,
        &["--strict", "-k", KUBERNETES, file.path().to_str().unwrap()],
    )
}

#[test]
fn the_kustomized_manifests_validate_against_the_kubernetes_schema() {
    let kubectl = Path::new("kubectl");
    if Command::new(kubectl)
        .arg("version")
        .arg("--client")
        .output()
        .is_err()
    {
        skip_outside_ci(
            "the_kustomized_manifests_validate_against_the_kubernetes_schema",
            "no kubectl",
        );
        return;
    }
    let rendered = ok_of(
        "kubectl kustomize deploy/k8s",
        &output(kubectl, &["kustomize", "deploy/k8s"]),
    );
    let bin = validator();
    let report = ok_of("kubernetes-validate", &validate(&bin, &rendered));
    let passed: Vec<&str> = report
        .lines()
        .filter(|l| l.contains(" passed for resource "))
        .collect();
    for object in [
        "namespace/strata",
        "persistentvolumeclaim/strata-data",
        "service/strata-coordinator",
        "deployment/strata-coordinator",
        "deployment/strata-learner",
        "deployment/strata-remote-actor",
    ] {
        assert!(
            passed
                .iter()
                .any(|l| l.contains(&format!("resource {object} "))),
            "{object} not validated:\n{report}"
        );
    }
    assert_eq!(passed.len(), 6, "{report}");
    // What the layout promises: everything in the namespace, the learner pod's containers on
    // one in-memory /dev/shm, probes on gRPC health.
    assert_eq!(
        rendered.matches("namespace: strata").count(),
        5,
        "{rendered}"
    );
    assert_eq!(rendered.matches("mountPath: /dev/shm").count(), 3);
    assert!(rendered.contains("medium: Memory"));
    assert!(rendered.matches("- health").count() >= 4, "{rendered}");

    // The validator is strict: a field no Deployment has is refused.
    let broken = rendered.replacen("  replicas: 1\n", "  replicas: 1\n  replica: 1\n", 1);
    assert_ne!(broken, rendered);
    let refused = validate(&bin, &broken);
    assert!(
        !refused.status.success(),
        "an unknown field passed: {}",
        String::from_utf8_lossy(&refused.stdout)
    );
}
