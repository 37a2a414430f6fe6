//! The fuzzers' corpora (`fuzz/corpus/<target>/`, seeded from real files)
//! and every input that once crashed a target (`fuzz/regressions/<target>/`)
//! run through the same decoders on stable, without the fuzzer.

use std::path::{Path, PathBuf};

fn inputs(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    files.retain(|p| p.is_file());
    files.sort();
    files
}

#[test]
fn every_corpus_and_regression_input_decodes_without_a_panic() {
    let fuzz = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz");
    for target in pedigree_fuzz::TARGETS {
        let seeds = inputs(&fuzz.join("corpus").join(target));
        assert!(!seeds.is_empty(), "fuzz/corpus/{target} has no seeds");
        let regressions = inputs(&fuzz.join("regressions").join(target));
        for file in seeds.iter().chain(&regressions) {
            let data = std::fs::read(file).unwrap();
            let outcome = std::panic::catch_unwind(|| pedigree_fuzz::run(target, &data));
            let Ok(accepted) = outcome else {
                panic!("{target}: {} panics", file.display());
            };
            // The seeds are real files: a decoder that refuses one broke.
            if seeds.contains(file) {
                assert!(accepted, "{target}: seed {} is refused", file.display());
            }
        }
    }
}
