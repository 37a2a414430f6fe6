//! Records the code revision for checkpoint provenance, and gives the binary
//! an rpath to the project's libtorch so it runs without `launch/env`.
use std::process::Command;

fn main() {
    let rev = Command::new("git")
        .args(["describe", "--always", "--dirty", "--abbrev=12"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=PEDIGREE_GIT_REV={rev}");
    println!("cargo:rerun-if-changed=../../.git/HEAD");
    println!("cargo:rerun-if-changed=../../.git/refs/heads");

    // torch-sys links libtorch from the venv's PyPI torch (LIBTORCH_USE_PYTORCH)
    // but sets no rpath; launch/env also puts it on LD_LIBRARY_PATH.
    println!("cargo:rerun-if-env-changed=VIRTUAL_ENV");
    if let Ok(venv) = std::env::var("VIRTUAL_ENV") {
        let lib = Command::new(format!("{venv}/bin/python"))
            .args([
                "-c",
                "import os, torch; print(os.path.join(os.path.dirname(torch.__file__), 'lib'))",
            ])
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
        if let Some(lib) = lib {
            println!("cargo:rustc-link-arg-bins=-Wl,-rpath,{lib}");
        }
    }
}
