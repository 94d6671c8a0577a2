//! Shared helpers of the integration tests: where the GALLOP data is, and the
//! skip-or-fail rule for tests that need it.

use std::path::PathBuf;

/// The GALLOP data directory (`$COSMA_GALLOP_DIR`, else `../shared/data/gallop`
/// beside the checkout), or `None` when it is absent. A fresh clone has no
/// `../shared`, so tests print that they are skipped and why; CI sets
/// `COSMA_REQUIRE_SHARED=1`, which turns a missing directory into a failure
/// so a skip can never hide there.
pub fn gallop_dir(test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os("COSMA_GALLOP_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/gallop"));
    if dir.join("base").is_dir() {
        return Some(dir);
    }
    if std::env::var_os("COSMA_REQUIRE_SHARED").is_some_and(|v| v != "0") {
        panic!("{test}: COSMA_REQUIRE_SHARED is set but the GALLOP data is not at {}", dir.display());
    }
    // Straight to stderr, not eprintln!: the test harness captures the
    // macros' output of passing tests, and a skip must be seen.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "{test}: SKIPPED: the GALLOP data is not at {} (set COSMA_GALLOP_DIR)",
        dir.display()
    );
    None
}

/// The three animals with their published patch counts.
#[allow(dead_code)]
pub const ANIMALS: [(&str, usize); 3] = [("horse", 115), ("camel", 100), ("elephant", 120)];
