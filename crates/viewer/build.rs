//! Bundles the browser player (web/src + three.js from the npm registry)
//! into `$OUT_DIR/viewer.js` with esbuild, so the binary carries it and a
//! recorded page opens with no network. `npm ci` runs here when web/'s
//! node_modules are missing or older than its lock file (`launch/setup`
//! runs it first on a fresh machine).

use std::path::Path;
use std::process::Command;

fn main() {
    let web = Path::new(env!("CARGO_MANIFEST_DIR")).join("web");
    for p in ["src", "build.mjs", "package.json", "package-lock.json"] {
        println!("cargo:rerun-if-changed={}", web.join(p).display());
    }
    let out = Path::new(&std::env::var("OUT_DIR").expect("cargo sets OUT_DIR")).join("viewer.js");
    let installed = web.join("node_modules").join(".package-lock.json");
    let stale = match (
        installed.metadata(),
        web.join("package-lock.json").metadata(),
    ) {
        (Ok(i), Ok(l)) => i.modified().ok() < l.modified().ok(),
        _ => true,
    };
    if stale {
        run(
            Command::new("npm")
                .args(["ci", "--no-audit", "--no-fund"])
                .current_dir(&web),
            "npm ci (installs three.js and esbuild from the npm registry)",
        );
    }
    run(
        Command::new("node")
            .arg("build.mjs")
            .env("VIEWER_OUT", &out)
            .current_dir(&web),
        "node build.mjs (bundles the viewer)",
    );
}

fn run(cmd: &mut Command, what: &str) {
    match cmd.status() {
        Ok(s) if s.success() => {}
        Ok(s) => panic!("{what} in crates/viewer/web failed with {s}"),
        Err(e) => panic!(
            "{what}: cannot start it ({e}); the viewer needs Node.js and npm (Debian: apt-get install nodejs npm)"
        ),
    }
}
