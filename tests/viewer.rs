//! `pedigree record` end to end: a trained checkpoint recorded on a
//! terrain, the page opened in headless Chromium (software WebGL) and
//! driven through its time slider, and the screenshots checked for the
//! robot — plus two checkpoints side by side and the CLI's errors.

mod common;

use std::path::{Path, PathBuf};

use common::{fail, pedigree, png_rgb, succeed, tiny_job, train};

/// The player's screenshot script (Playwright driving Debian's chromium).
fn screenshot_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../viewer/web/test/screenshot.mjs")
}

/// Opens `page`, steps the slider to frame 0 and the middle frame, and
/// returns the script's JSON line.
fn screenshots(page: &Path, prefix: &Path) -> serde_json::Value {
    assert!(
        Path::new("/usr/bin/chromium").exists(),
        "the viewer test needs Debian's chromium (launch/setup --tests installs it as root: apt-get install chromium)"
    );
    let out = succeed(
        std::process::Command::new("node")
            .arg(screenshot_script())
            .arg(page)
            .arg(prefix),
    );
    let line = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(line.trim()).unwrap_or_else(|e| panic!("{e}: {line}"))
}

/// Pixels of the robot's base: the player draws it orange (#ff6a00), which
/// lit and shaded stays red-dominant with green at 0.2–0.55 of red and no
/// blue; nothing else in the scene (terrain greens and greys, a yellow
/// treat, a white ring, a cyan trail) falls in that range.
fn base_pixels(px: &[[u8; 3]], x0: u32, x1: u32, width: u32) -> usize {
    px.iter()
        .enumerate()
        .filter(|(i, _)| {
            let x = *i as u32 % width;
            x >= x0 && x < x1
        })
        .filter(|(_, p)| {
            let (r, g, b) = (p[0] as f32, p[1] as f32, p[2] as f32);
            r >= 110.0 && b <= 40.0 && g >= 0.22 * r && g <= 0.55 * r
        })
        .count()
}

#[test]
fn a_recorded_checkpoint_plays_in_headless_chromium_and_shows_the_robot() {
    let dir = tempfile::tempdir().unwrap();
    let job = tiny_job(dir.path(), "walker", "");
    succeed(&mut train(&job, &dir.path().join("runs")));
    let ckpts = dir.path().join("runs/walker/checkpoints");
    let out = dir.path().join("rec");
    let done = succeed(
        pedigree()
            .arg("record")
            .arg(ckpts.join("latest.json"))
            .args([
                "--terrain",
                "rough:0.5",
                "--seconds",
                "4",
                "--seed",
                "3",
                "--out",
            ])
            .arg(&out),
    );
    let said = String::from_utf8_lossy(&done.stdout);
    assert!(said.contains("201 frames"), "{said}");
    let ep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("episode.json")).unwrap()).unwrap();
    assert_eq!(ep["format"], "pedigree-episode");
    assert_eq!(ep["episodes"][0]["policy"], "mean");
    assert!(ep["episodes"][0]["label"]
        .as_str()
        .unwrap()
        .contains("iteration 3"));
    let page = out.join("index.html");
    let html = std::fs::read_to_string(&page).unwrap();
    // Self-contained: no script or stylesheet comes from elsewhere.
    assert!(!html.contains("<script src") && !html.contains("<link rel=\"stylesheet\" href"));

    let shot = screenshots(&page, &dir.path().join("shot"));
    assert_eq!(shot["frames"], 201);
    assert_eq!(shot["frame_shown"], serde_json::json!([0, 100]));
    let (w, h, first) = png_rgb(&dir.path().join("shot-0.png"));
    let (_, _, middle) = png_rgb(&dir.path().join("shot-1.png"));
    assert_eq!((w, h), (1280, 720));
    for (name, px) in [("frame 0", &first), ("frame 100", &middle)] {
        let n = base_pixels(px, 0, w, w);
        assert!(
            n > 1500,
            "{name}: only {n} base-coloured pixels: no robot in view"
        );
    }
    // Not one picture twice: the slider moved the scene.
    let changed = first.iter().zip(&middle).filter(|(a, b)| a != b).count();
    assert!(
        changed > 2000,
        "only {changed} pixels differ between frames 0 and 100"
    );
}

#[test]
fn two_checkpoints_play_side_by_side() {
    let dir = tempfile::tempdir().unwrap();
    let job = tiny_job(dir.path(), "pair", "");
    succeed(&mut train(&job, &dir.path().join("runs")));
    let ckpts = dir.path().join("runs/pair/checkpoints");
    let out = dir.path().join("cmp");
    succeed(
        pedigree()
            .arg("record")
            .args(["--terrain", "flat:0", "--seconds", "2", "--out"])
            .arg(&out)
            .arg("--compare")
            .arg(ckpts.join("ckpt_000002.json"))
            .arg(ckpts.join("ckpt_000003.json")),
    );
    let ep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("episode.json")).unwrap()).unwrap();
    let eps = ep["episodes"].as_array().unwrap();
    assert_eq!(eps.len(), 2);
    assert!(eps[0]["label"].as_str().unwrap().contains("iteration 2"));
    assert!(eps[1]["label"].as_str().unwrap().contains("iteration 3"));
    // The same seed: both start from the same pose.
    let p0 = &eps[0]["poses"].as_array().unwrap()[..7];
    let p1 = &eps[1]["poses"].as_array().unwrap()[..7];
    assert_eq!(p0, p1);
    let shot = screenshots(&out.join("index.html"), &dir.path().join("cmp"));
    assert_eq!(shot["episodes"], 2);
    let (w, _, px) = png_rgb(&dir.path().join("cmp-1.png"));
    for (side, (x0, x1)) in [("left", (0, w / 2)), ("right", (w / 2, w))] {
        let n = base_pixels(&px, x0, x1, w);
        assert!(n > 1000, "{side} panel: only {n} base-coloured pixels");
    }
}

#[test]
fn record_errors_name_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let err = fail(
        pedigree()
            .arg("record")
            .arg(dir.path().join("nope.json"))
            .args(["--terrain", "flat:0"]),
    );
    assert!(err.contains("nope.json"), "{err}");
    let err = fail(pedigree().arg("record").args(["--terrain", "lava:0.5"]));
    assert!(err.contains("lava"), "{err}");
    let err = fail(
        pedigree()
            .arg("record")
            .args(["--terrain", "flat:0", "--seconds", "0"]),
    );
    assert!(err.contains("--seconds"), "{err}");
    // The zero policy needs no checkpoint.
    let out = dir.path().join("zero");
    succeed(
        pedigree()
            .arg("record")
            .args(["--terrain", "flat:0", "--seconds", "1", "--out"])
            .arg(&out),
    );
    assert!(out.join("index.html").exists());
}

/// Magenta marker pixels (#ff2bd6 lit and shaded: red and blue high, green
/// low), which nothing else in the scene is.
fn marker_pixels(px: &[[u8; 3]]) -> usize {
    px.iter()
        .filter(|p| {
            let (r, g, b) = (p[0] as u32, p[1] as u32, p[2] as u32);
            r > 120 && b > 90 && g * 2 < b && g * 2 < r
        })
        .count()
}

/// A stock robot's config from `configs/robots/`, with its URDF path made
/// absolute, written into `dir`.
fn stock_env(dir: &Path, robot: &str) -> PathBuf {
    let stock = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/stock-robots");
    assert!(
        stock.join("VERSION").exists(),
        "the stock robots are missing: run ./launch/setup"
    );
    let env = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../configs/robots/{robot}.toml")),
    )
    .unwrap()
    .replace(
        "../../.venv/stock-robots",
        &stock.canonicalize().unwrap().display().to_string(),
    );
    let file = dir.join(format!("{robot}_env.toml"));
    std::fs::write(&file, env).unwrap();
    file
}

/// Records `robot` holding its pose for 2 s; returns what `record` said,
/// the page's warnings and the first screenshot's pixels.
fn record_stock(dir: &Path, robot: &str) -> (String, Vec<String>, Vec<[u8; 3]>) {
    let out = dir.join(format!("rec-{robot}"));
    let done = succeed(
        pedigree()
            .arg("record")
            .args(["--terrain", "flat:0", "--seconds", "2", "--env"])
            .arg(stock_env(dir, robot))
            .arg("--out")
            .arg(&out),
    );
    let shot = screenshots(&out.join("index.html"), &dir.join(format!("shot-{robot}")));
    assert_eq!(shot["frames"], 101, "{robot}");
    let (_, _, px) = png_rgb(&dir.join(format!("shot-{robot}-0.png")));
    let warnings = shot["warnings"]
        .as_array()
        .expect("the page's warnings")
        .iter()
        .map(|w| w.as_str().unwrap().to_string())
        .collect();
    (
        String::from_utf8_lossy(&done.stderr).into_owned(),
        warnings,
        px,
    )
}

#[test]
fn a_robot_made_of_meshes_shows_its_body() {
    let dir = tempfile::tempdir().unwrap();
    // The Mini Cheetah as shipped: every visual an OBJ mesh (65k triangles,
    // simplified to the page's budget), its URDF without colours, so the
    // trunk is drawn in the base's orange.
    let (said, warnings, px) = record_stock(dir.path(), "mini_cheetah");
    assert!(warnings.is_empty(), "{warnings:?}");
    assert!(
        said.contains("4 mesh file(s), 65232 triangles, drawn with"),
        "{said}"
    );
    assert!(!said.contains("marker"), "{said}");
    let (w, _, _) = png_rgb(&dir.path().join("shot-mini_cheetah-0.png"));
    let body = base_pixels(&px, 0, w, w);
    assert!(
        body > 2000,
        "only {body} trunk pixels: the body mesh is not drawn"
    );
    assert_eq!(marker_pixels(&px), 0);
}

#[test]
fn shapes_the_page_cannot_draw_are_markers_and_the_page_still_plays() {
    let dir = tempfile::tempdir().unwrap();
    // The Laikago as shipped: mesh visuals, and toes whose visuals are
    // spheres of radius 0.
    let (said, warnings, px) = record_stock(dir.path(), "laikago");
    for toe in ["toeFR", "toeFL", "toeRR", "toeRL"] {
        assert!(
            said.contains(&format!(
                "link {toe}: sphere of radius 0 (must be > 0); drawn as a marker"
            )),
            "{said}"
        );
    }
    assert!(said.contains("mesh file(s)"), "{said}");
    // The page says so too, and draws the body (the markers themselves sit
    // inside the feet's meshes).
    assert_eq!(warnings.len(), 4, "{warnings:?}");
    assert!(
        warnings.iter().all(|w| w.contains("sphere of radius 0")),
        "{warnings:?}"
    );
    let link_grey = px
        .iter()
        .filter(|p| {
            let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
            // #555b66 lit and shaded: dark, blue a little above red
            (40..140).contains(&r) && b >= r && b - r < 30 && (g - r).abs() < 20
        })
        .count();
    assert!(
        link_grey > 2000,
        "only {link_grey} leg pixels: the legs' meshes are not drawn"
    );
}
